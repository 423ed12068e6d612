"""The roundabout prompt: the thesis's "Roundabout Environment" listings.

* Part 1, basic information and task description, is the static ``system`` text: the
  mature-driving-assistant sentence, the environment description, the three rules, the five
  actions and how to read the scene.
* Part 2, the scene description: the lanes of the ring, the ego lane and speed, and per lane how
  many vehicles are ahead and behind with the closest one's distance.
* Part 3, the safety verification: attention points 1-5, the last action and the answer format.

Deviations from the listings, on purpose:

* "You are Claude, a large language model." is left out: the same prompt goes to Claude, Phi-3
  and any OpenAI-compatible model. The assistant sentence is kept as it stands.
* Lanes are numbered Lane-0 (inner) and Lane-1 (outer) throughout, as highway-env and the wire
  contract index them; the listing's header says "Lane-1, Lane-2" while its loop prints Lane-0/1.
* The listing prints ``ego_vy`` as the speed; this prints the ego's speed (the norm of vx, vy).
* The rules are introduced as "rules for roundabout driving" (the listing says "highway", a
  copy-paste slip given rule 3), and the parts are separated by blank lines (the listing
  concatenates them without a separator).
* "Vehicles behind" and the closing-in speed of the closest vehicle are added to the lane info,
  and the answer format line has no trailing full stop, like the highway prompt's.

Distances are between vehicle centres (the listing's ``min(abs(veh_y))``), not bumper gaps:
on a ring the projection on the ego's heading that gives highway gaps is a poor measure.
"""

from __future__ import annotations

from functools import lru_cache

from oracle_service.contract.schemas import ACTION_NAMES
from oracle_service.domain.prompts._format import half, metres
from oracle_service.domain.prompts.highway import ACTIONS_TEXT, ANSWER_FORMAT
from oracle_service.domain.scene import Scene, Vehicle

BASIC_INFO = """You are now acting as a mature driving assistant, who can give accurate and \
correct advice for human drivers in complex urban driving scenarios.

The ego-vehicle is approaching a roundabout with flowing traffic. Ego must handle lane changes \
and longitudinal control to pass the roundabout as fast as possible while avoiding collisions.

There are several rules for roundabout driving:
1. Maintain a safe distance from the car ahead.
2. Avoid frequent lane changes; double-check before switching lanes.
3. On a roundabout, complete half a circle before continuing forward."""

READING_GUIDE = """How to read the scenario: the lanes of the roundabout are numbered from the \
inside, Lane-0 being the inner lane, so LANE_LEFT moves towards the inner lane and LANE_RIGHT \
towards the outer lane. Distances are between vehicle centres, in metres; speeds are in m/s."""

SYSTEM_FULL = f"{BASIC_INFO}\n\n{ACTIONS_TEXT}\n\n{READING_GUIDE}"

SYSTEM_MINIMAL = """You are a driving assistant at a roundabout. Actions: LANE_LEFT, IDLE, \
LANE_RIGHT, FASTER, SLOWER. Lane-0 is the inner lane; LANE_LEFT moves inwards, LANE_RIGHT \
outwards. Per lane: vehicles ahead and behind and the closest one's centre distance [m]."""

SYSTEM = {"full": SYSTEM_FULL, "no_verification": SYSTEM_FULL, "minimal": SYSTEM_MINIMAL}

ATTENTION_POINTS = """Attention points:
1. Safety is the main priority; avoid collisions at all costs.
2. When merging into the roundabout, check for traffic and slow down if necessary.
3. Avoid excessive idling. Make efficient decisions unless safety is compromised.
4. Always verify the safety of your decision. If unsafe, redo the decision process.
5. Choose one from: IDLE, SLOWER, FASTER, LANE_LEFT, LANE_RIGHT."""

_LAST_ACTIONS: tuple[str | None, ...] = (None, *ACTION_NAMES)


def _tail(variant: str, last: str | None) -> str:
    """The closing part: attention points (full only), the last action and the answer format."""
    if variant == "minimal":
        return f"Last action: {last or 'none (first decision)'}. Answer only as:\n{ANSWER_FORMAT}"
    said = "none (this is the first decision)" if last is None else f"'{last}'"
    closing = f"Your last action was {said}. Recommend action only as:\n{ANSWER_FORMAT}"
    return f"{ATTENTION_POINTS}\n\n{closing}" if variant == "full" else closing


_TAILS = {(v, last): _tail(v, last) for v in SYSTEM for last in _LAST_ACTIONS}


def _lane_name(index: int, lanes: int) -> str:
    if lanes == 1:
        return "Lane-0"
    if index == 0:
        return "Lane-0 (inner)"
    if index == lanes - 1:
        return f"Lane-{index} (outer)"
    return f"Lane-{index}"


@lru_cache(maxsize=64)
def _layout(lanes: int, ego: int) -> tuple[str, str, str]:
    """Full header before the ego speed, after it, and the minimal header after the speed."""
    listed = ", ".join(_lane_name(i, lanes) for i in range(lanes))
    road = (
        f"There is 1 lane on the roundabout: {listed}."
        if lanes == 1
        else f"There are {lanes} lanes on the roundabout: {listed}."
    )
    before = (
        f"Here is the current scenario:\n{road}\nEgo vehicle:\n"
        f"    Current lane: {_lane_name(ego, lanes)}\n    Current speed: "
    )
    return before, " m/s\nLane info:", f" m/s; lanes Lane-0 (inner) to Lane-{lanes - 1}."


def _closest(vehicles: list[Vehicle], where: str) -> str:
    if not vehicles:
        return f"No vehicles {where}."
    nearest = min(vehicles, key=lambda v: (v.distance, v.row))
    distance = nearest.distance
    text = f"{len(vehicles)} vehicle(s) {where}, closest {metres(distance)} m away"
    if distance > 1e-6:
        range_rate = (nearest.dx * nearest.dvx + nearest.dy * nearest.dvy) / distance
        if round(range_rate * 2) < 0:
            return f"{text}, closing in at {half(-range_rate)} m/s."
    return f"{text}."


def build_user(scene: Scene, variant: str) -> str:
    """The scene description and the closing part for ``variant`` (already validated)."""
    lanes = scene.lanes_count
    before, after, minimal_after = _layout(lanes, scene.ego_lane)
    ahead: list[list[Vehicle]] = [[] for _ in range(lanes)]
    behind: list[list[Vehicle]] = [[] for _ in range(lanes)]
    for vehicle in scene.vehicles:
        if 0 <= vehicle.lane < lanes:
            (ahead if vehicle.dx >= 0.0 else behind)[vehicle.lane].append(vehicle)
    tail = _TAILS.get((variant, scene.last_action)) or _tail(variant, scene.last_action)
    speed = half(scene.ego_speed)
    if variant == "minimal":
        parts = [f"Ego: Lane-{scene.ego_lane}, {speed}{minimal_after}"]
        for i in range(lanes):
            parts.append(f"Lane-{i}: ahead {_short(ahead[i])}; behind {_short(behind[i])}")
        parts.append(tail)
        return "\n".join(parts)
    parts = [f"{before}{speed}{after}"]
    for i in range(lanes):
        parts.append(f"    Lane-{i}: {_closest(ahead[i], 'ahead')} {_closest(behind[i], 'behind')}")
    return "\n".join(parts) + "\n\n" + tail


def _short(vehicles: list[Vehicle]) -> str:
    if not vehicles:
        return "none"
    return f"{len(vehicles)}, closest {metres(min(v.distance for v in vehicles))} m"
