"""The teacher's two driving styles: thresholds of its highway and roundabout rules.

* ``careful``: the numbers of the oracle's rule-based heuristic (``HighwayParams`` and
  ``RoundaboutParams`` in :mod:`oracle_service.domain.heuristic`; a test keeps them equal). Reading
  only the prompt with these numbers, the teacher should decide as the heuristic does wherever
  the prompt carries what the heuristic looks at: a test of the prompt.
* ``assertive``: shorter accepted gaps and time gaps, a higher cruise speed, keener to
  overtake. The benchmark's teacher: a function of the scene the prompt shows, like ``careful``,
  but not the heuristic's answers. FROZEN (issue 15): its numbers are committed with a test of
  how often it disagrees with the heuristic on the benchmark's training states; change them only
  with that test and the results that depend on them.

The numbers are copied here, not imported: the teacher reads text and knows nothing of the
oracle's code.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class HighwayRules:
    """Thresholds of the highway rules (:mod:`fakes.teacher.highway`)."""

    min_gap: float = 6.0  # [m] bumper-to-bumper gap never to be eaten into
    min_headway: float = 0.8  # [s] time gap to the leader below which the ego slows down
    safe_headway: float = 1.2  # [s] time gap that must remain after speeding up
    min_ttc: float = 5.0  # [s] time to collision with the leader below which the ego slows down
    brake: float = 2.5  # [m/s²] deceleration the ego can count on
    max_closing: float = 6.0  # [m/s] no FASTER that would close in on the leader faster
    speed_step: float = 3.4  # [m/s] target-speed change of one FASTER / SLOWER
    period: float = 1.0  # [s] time until the next decision
    cruise_speed: float = 29.0  # [m/s] no FASTER at or above this speed
    rear_min_ttc: float = 3.0  # [s] a follower closer in time than this makes braking unsafe
    rear_min_gap: float = 5.0  # [m] ... and so does a closing follower nearer than this
    critical_ttc: float = 2.5  # [s] the front is critical below this: brake whatever is behind
    lane_gain: float = 3.0  # [m/s] expected speed a new lane must offer over the current one
    lane_horizon: float = 5.0  # [s] horizon over which a lane's free gap counts as speed
    lc_front_headway: float = 1.2  # [s] time gap to the new leader right after a change
    lc_rear_headway: float = 1.0  # [s] the new follower's time gap to the ego after a change
    lc_min_ttc: float = 6.0  # [s] to the new leader and from the new follower
    follower_brake: float = 2.0  # [m/s²] braking a lane change may impose on the new follower
    escape_gap: float = 0.5  # [m] gap to the current leader that must remain while moving out
    escape_time: float = 0.6  # [s] time the ego needs to move its body out of the lane


@dataclass(frozen=True, slots=True)
class RoundaboutRules:
    """Thresholds of the roundabout rules (:mod:`fakes.teacher.roundabout`)."""

    cruise_speed: float = 15.0  # [m/s] no FASTER at or above this
    conflict_distance: float = 7.0  # [m] centre distance that counts as a conflict
    conflict_horizon: float = 3.0  # [s] only conflicts this soon count
    min_headway: float = 1.5  # [s] to the vehicle ahead in the ego's lane
    min_gap: float = 6.0  # [m] bumper to bumper, to the vehicle ahead in the ego's lane
    vehicle_length: float = 5.0  # [m] what a centre distance loses to bumper-to-bumper


@dataclass(frozen=True, slots=True)
class Profile:
    """A driving style: a name and the thresholds of both envs' rules."""

    name: str
    highway: HighwayRules
    roundabout: RoundaboutRules


CAREFUL = Profile("careful", HighwayRules(), RoundaboutRules())

# Frozen with tests/fakes/teacher/test_rules.py::test_assertive_disagrees_with_the_heuristic
# (and the rules of fakes.teacher.highway as they read the prompt): it disagrees with the
# heuristic on 16.5 % of the test's 400 training states and 18.7 % of bootstrap_rows(600, seed=0)
# (benchmarks/results/prompt_teacher.json).
ASSERTIVE = Profile(
    "assertive",
    HighwayRules(
        min_headway=0.6,
        safe_headway=0.9,
        min_ttc=4.0,
        cruise_speed=30.0,
        lane_gain=1.5,
        lc_front_headway=0.9,
        lc_rear_headway=0.8,
        lc_min_ttc=5.0,
    ),
    RoundaboutRules(
        cruise_speed=16.0, conflict_distance=5.0, conflict_horizon=2.0, min_headway=1.0
    ),
)

PROFILES: dict[str, Profile] = {p.name: p for p in (CAREFUL, ASSERTIVE)}


def profile(name: str) -> Profile:
    """The named profile; ``ValueError`` names an unknown one and the known ones."""
    try:
        return PROFILES[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown teacher profile {name!r}; expected one of {sorted(PROFILES)}"
        ) from None
