"""Drive seeded highway-env episodes with the heuristic driver and simple baselines.

The episodes are the evaluation's (:func:`trainer.evaluation.driving.evaluate`, as
``python -m trainer.evaluate`` drives them): its env (:func:`trainer.envs.make_env` of the
setting), its episode loop and its definitions of a crash, a lane change and the mean speed
(:class:`trainer.evaluation.results.EpisodeResult`). The driver stands where the evaluation asks
the oracle: every decision goes the way the service's heuristic link sees it (the live env
observed with the wire contract's own observer, ``trainer.observation.OracleObserver``, the JSON
body validated as an ``Observation`` and analysed into a ``Scene``), the policy's action is the
answer, and the evaluation's oracle policy (:class:`trainer.evaluation.runs.OraclePolicy`) steps
it. No oracle process runs: the answers come from this process (:class:`SceneOracle`). Episode
``k`` is ``env.reset(seed=seed0 + k)``, so runs are repeatable.

Columns: success (no collision of the ego during the whole episode, including other vehicles
running into it), mean speed (the ego's speed after every decision step, averaged over all steps
of all episodes), lane changes per minute of driving (the ego's lane index changing between two
consecutive decisions while it stays on the same road segment), episodes and wall time.

    .venv/bin/python -m benchmarks.heuristic_driver --episodes 50 --env both --seed0 0
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import sys
import time
import timeit
from collections.abc import Callable
from dataclasses import asdict, dataclass

import highway_env
import httpx

from benchmarks._util import save_result
from oracle_service.contract.schemas import ACTION_NAMES, ENV_NAMES, Action, Observation
from oracle_service.domain.heuristic import decide
from oracle_service.domain.scene import Scene, analyse
from trainer.client import OracleClient
from trainer.envs import EnvConfig, preset
from trainer.evaluation.driving import evaluate
from trainer.evaluation.results import EpisodeResult, summarize
from trainer.evaluation.runs import OraclePolicy

# highway: DiLu's setting (trainer.envs.PRESETS["dilu"]: highway-v0, 4 lanes, density 2, 30 s,
# ego spacing 4, target speeds 5..32 m/s in 9); roundabout: roundabout-v0 with highway-env's own
# traffic, duration and actions. Their Kinematics observation config is the agent's and goes
# unread here: every decision is taken on OracleObserver's own observation.
SETTINGS: dict[str, EnvConfig] = {
    "highway": preset("dilu"),
    "roundabout": EnvConfig(env="roundabout"),
}

Policy = Callable[[Scene], Action]


def _heuristic(scene: Scene) -> Action:
    return decide(scene).action


def _idle(scene: Scene) -> Action:
    return Action.IDLE


def _keep_distance(scene: Scene) -> Action:
    """A ten-line rule: keep a 1.5 s time gap to the leader, never change lanes."""
    leader = scene.current.leader
    if leader is not None and (leader.time_headway < 1.5 or leader.ttc < 4.0):
        return Action.SLOWER
    if leader is None or leader.time_headway > 3.0:
        return Action.FASTER
    return Action.IDLE


def _make_random(seed: int) -> Policy:
    rng = random.Random(seed)
    return lambda scene: Action(rng.randrange(5))


POLICIES: dict[str, Callable[[int], Policy]] = {
    "heuristic": lambda seed: _heuristic,
    "idle": lambda seed: _idle,
    "keep-distance": lambda seed: _keep_distance,
    "faster": lambda seed: lambda scene: Action.FASTER,
    "slower": lambda seed: lambda scene: Action.SLOWER,
    "random": _make_random,
}


class SceneOracle:
    """A driver as the oracle the evaluation asks: ``POST /recommend`` answered in this process
    by the policy ``POLICIES[name](seed)`` of the episode's seed, on the scene of the request.

    The evaluation drives the episodes one at a time (``batch=1``) in seed order, so a request
    without ``last_action`` starts the next episode: its seed is ``seed0`` plus the episodes
    begun before it. With ``trace``, the decisions of each episode are kept as lines (at one
    decision a second, ``t`` is the decision's second)."""

    def __init__(self, name: str, seed0: int, trace: bool = False) -> None:
        self.name, self.seed0, self.trace = name, seed0, trace
        self.episodes = 0
        self.policy: Policy | None = None
        self.lines: list[list[str]] = []  # per episode begun, its decisions (with trace)

    def client(self) -> OracleClient:
        return OracleClient("http://scene-oracle.invalid", transport=httpx.MockTransport(self))

    def __call__(self, request: httpx.Request) -> httpx.Response:
        if request.method != "POST" or request.url.path != "/recommend":
            return httpx.Response(404, json={"detail": f"{request.url.path}: only /recommend"})
        body = json.loads(request.content)
        if "last_action" not in body:  # an episode's first decision
            self.policy = POLICIES[self.name](self.seed0 + self.episodes)
            self.episodes += 1
            self.lines.append([])
        if self.policy is None:
            return httpx.Response(409, json={"detail": "a decision before its episode's first"})
        scene = analyse(Observation.model_validate(body))
        action = self.policy(scene)
        if self.trace:
            reason = decide(scene).reason if self.name == "heuristic" else ""
            lines = self.lines[-1]
            lines.append(_trace_line(len(lines), scene, action, reason))
        return httpx.Response(200, json={"action": int(action), "label": ACTION_NAMES[action]})


@dataclass
class Summary:
    env: str
    policy: str
    episodes: int
    success_rate: float
    mean_speed: float  # [m/s] over all steps of all episodes
    lane_changes_per_min: float
    wall_s: float
    crashed_seeds: list[int]


def episodes_of(env_name: str, policy_name: str, episodes: int, seed0: int,
                trace: bool = False) -> tuple[list[EpisodeResult], SceneOracle]:  # fmt: skip
    """The evaluation's episodes of ``policy_name`` in setting ``env_name``, and the oracle that
    answered them (its trace)."""
    oracle = SceneOracle(policy_name, seed0, trace)
    with oracle.client() as client:
        results = evaluate({policy_name: OraclePolicy()}, SETTINGS[env_name], episodes, seed0,
                           client, prompt=None, batch=1)  # fmt: skip
    if oracle.episodes != episodes:
        raise RuntimeError(f"{episodes} episodes driven, {oracle.episodes} begun by the oracle")
    return results, oracle


def run(env_name: str, policy_name: str, episodes: int, seed0: int, trace: bool) -> Summary:
    started = time.perf_counter()
    results, oracle = episodes_of(env_name, policy_name, episodes, seed0, trace)
    wall = time.perf_counter() - started
    crashed = [r for r in results if r.crashed]
    print(f"{env_name:10s} {policy_name:13s} {episodes} episodes, crashes {len(crashed)}",
          file=sys.stderr)  # fmt: skip
    if trace:
        for r in crashed:
            print(f"  crash at seed {r.seed}:", file=sys.stderr)
            for line in oracle.lines[r.seed - seed0][-6:]:
                print(f"    {line}", file=sys.stderr)
    (summary,) = summarize(results)
    return Summary(
        env=env_name,
        policy=policy_name,
        episodes=episodes,
        success_rate=summary.success_rate,
        mean_speed=summary.mean_speed,
        lane_changes_per_min=summary.lane_changes_per_min,
        wall_s=wall,
        crashed_seeds=[r.seed for r in crashed],
    )


def _trace_line(t: int, scene: Scene, action: Action, reason: str) -> str:
    near = sorted(scene.vehicles, key=lambda v: v.distance)[:4]
    others = " ".join(f"[L{v.lane} dx{v.dx:+.0f} dy{v.dy:+.1f} dv{v.dvx:+.1f}]" for v in near)
    return (
        f"t={t:4d} lane={scene.ego_lane} y={scene.ego_position[1]:5.1f} "
        f"v={scene.ego_speed:4.1f} {action.name:10s} {reason} | {others}"
    )


def format_table(summaries: list[Summary]) -> str:
    header = (
        f"| {'env':10s} | {'policy':13s} | success | mean speed [m/s] | lane changes/min "
        f"| episodes | wall [s] |"
    )
    lines = [header, "|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|"]
    for s in summaries:
        lines.append(
            f"| {s.env:10s} | {s.policy:13s} | {s.success_rate:6.0%}  | {s.mean_speed:16.1f} "
            f"| {s.lane_changes_per_min:16.2f} | {s.episodes:8d} | {s.wall_s:8.1f} |"
        )
    return "\n".join(lines)


def decide_time_us() -> float:
    """The heuristic's own cost: one decision on a busy highway scene (the ego and 12 others on
    4 lanes), the best of three repeats of 200 calls, in microseconds (a benchmark, not a test
    bound)."""
    lane_width, ego_lane, speed = 4.0, 1, 25.0
    rows = [[1.0, 100.0, ego_lane * lane_width, speed, 0.0]]
    for lane in range(4):
        for dx in (-30.0, 15.0, 40.0):
            rows.append([1.0, dx, (lane - ego_lane) * lane_width, 20.0 + lane - speed, 0.0])
    scene = analyse(Observation(env="highway", kinematics=rows, lanes_count=4))
    return min(timeit.repeat(lambda: decide(scene), number=200, repeat=3)) / 200 * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--env", choices=[*ENV_NAMES, "both"], default="both")
    parser.add_argument("--seed0", type=int, default=0, help="episode k uses seed seed0 + k")
    parser.add_argument(
        "--policy",
        default="heuristic,idle,keep-distance",
        help=f"comma-separated list of {', '.join(POLICIES)}",
    )
    parser.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    parser.add_argument("--trace", action="store_true", help="print the decisions before crashes")
    args = parser.parse_args(argv)

    policies = [p.strip() for p in args.policy.split(",") if p.strip()]
    unknown = [p for p in policies if p not in POLICIES]
    if unknown:
        parser.error(f"unknown policy {unknown}; choose from {', '.join(POLICIES)}")
    if args.episodes < 1:
        parser.error(f"--episodes must be at least 1, got {args.episodes}")
    envs = list(ENV_NAMES) if args.env == "both" else [args.env]

    summaries = [
        run(env_name, policy, args.episodes, args.seed0, args.trace)
        for env_name in envs
        for policy in policies
    ]
    print(
        "Lane changes count the ego's lane index changing between consecutive decisions "
        "(same road segment)."
    )
    print(f"Seeds {args.seed0}..{args.seed0 + args.episodes - 1}; success = no collision.")
    print(format_table(summaries))
    decide_us = decide_time_us()
    print(f"decide() on a 13-vehicle highway scene: {decide_us:.1f} µs a call (best of 3 × 200)")
    payload = {
        "decide_us": decide_us,
        "seed0": args.seed0,
        "episodes": args.episodes,
        "lane_change_count": "ego lane_index change between decisions, same road segment",
        "python": platform.python_version(),
        "highway_env": getattr(highway_env, "__version__", "unknown"),
        "results": [asdict(s) for s in summaries],
    }
    save_result(f"heuristic_driver-{args.env}-{args.seed0}", payload, args.json)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
