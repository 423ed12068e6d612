"""Drive seeded highway-env episodes with the heuristic driver and simple baselines.

Every decision goes the way the service's heuristic link sees it: the live env is observed with
the wire contract's own observer (``trainer.observation.OracleObserver``), validated as an
``Observation``, analysed into a ``Scene`` and handed to a policy; the chosen action is stepped
in the env. Episode ``k`` is ``env.reset(seed=seed0 + k)``, so runs are repeatable.

Columns: success (no collision of the ego during the whole episode, including other vehicles
running into it), mean speed (the ego's speed after every decision step, averaged over all steps
of all episodes), lane changes per minute of driving (the ego's lane index changing between two
consecutive decisions while it stays on the same road segment), episodes and wall time.

    .venv/bin/python -m benchmarks.heuristic_driver --episodes 50 --env both --seed0 0
"""

from __future__ import annotations

import argparse
import platform
import random
import sys
import time
import timeit
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import highway_env

from benchmarks._util import save_result
from oracle_service.heuristic import decide
from oracle_service.scene import Scene, analyse
from oracle_service.schemas import ENV_NAMES, Action, Observation
from trainer.envs import PRESETS, EnvConfig
from trainer.observation import OracleObserver


def _highway_env_setting(config: EnvConfig) -> tuple[str, dict[str, Any]]:
    """The env id and the complete highway-env config of a fixed ``EnvConfig``: its
    ``highway_env_config()`` plus the knobs ``trainer.envs.make_env`` would set at every reset
    (fixed numbers in a preset, so they can go into the config once)."""
    knobs = {"vehicles_density": config.vehicles_density, "ego_spacing": config.ego_spacing}
    if any(isinstance(v, tuple | list) for v in knobs.values()):
        raise ValueError(f"the benchmark needs fixed knobs, got {knobs}")
    if config.initial_spacing != 1.0 or config.initial_lane is not None:
        raise ValueError(
            "initial_spacing and initial_lane need trainer.envs.make_env's wrapper, not gym.make"
        )
    return config.env_id, {**config.highway_env_config(), **knobs}


# highway: DiLu's setting (trainer.envs.PRESETS["dilu"]: highway-v0, 4 lanes, density 2, 30 s,
# ego spacing 4, target speeds 5..32 m/s in 9). Its Kinematics observation config is the agent's
# and goes unread here: every decision is taken on OracleObserver's own observation.
ENV_CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "highway": _highway_env_setting(PRESETS["dilu"]),
    "roundabout": ("roundabout-v0", {}),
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


@dataclass
class EpisodeResult:
    seed: int
    crashed: bool
    steps: int
    mean_speed: float  # [m/s]
    lane_changes: int
    crash_trace: list[str] = field(default_factory=list)  # last decisions before a crash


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


def make_env(env_name: str) -> gym.Env:
    env_id, config = ENV_CONFIGS[env_name]
    return gym.make(env_id, config=config)


def run_episode(
    env: gym.Env, observer: OracleObserver, policy: Policy, seed: int, trace: bool = False
) -> EpisodeResult:
    env.reset(seed=seed)
    ego = env.unwrapped.vehicle
    last_action: str | None = None
    speeds: list[float] = []
    lane_changes = 0
    recent: list[str] = []
    done = False
    while not done:
        scene = analyse(Observation(**observer.observe(last_action)))
        action = policy(scene)
        if trace:
            reason = decide(scene).reason if policy is _heuristic else ""
            recent = [*recent[-5:], _trace_line(env, scene, action, reason)]
        before = ego.lane_index
        _, _, terminated, truncated, _ = env.step(int(action))
        ego = env.unwrapped.vehicle
        after = ego.lane_index
        if before[:2] == after[:2] and before[2] != after[2]:
            lane_changes += 1
        speeds.append(float(ego.speed))
        last_action = action.name
        done = terminated or truncated
    crashed = bool(ego.crashed)
    return EpisodeResult(
        seed=seed,
        crashed=crashed,
        steps=len(speeds),
        mean_speed=sum(speeds) / max(len(speeds), 1),
        lane_changes=lane_changes,
        crash_trace=recent if crashed else [],
    )


def _trace_line(env: gym.Env, scene: Scene, action: Action, reason: str) -> str:
    t = env.unwrapped.time
    near = sorted(scene.vehicles, key=lambda v: v.distance)[:4]
    others = " ".join(f"[L{v.lane} dx{v.dx:+.0f} dy{v.dy:+.1f} dv{v.dvx:+.1f}]" for v in near)
    return (
        f"t={t:4.0f} lane={scene.ego_lane} y={scene.ego_position[1]:5.1f} "
        f"v={scene.ego_speed:4.1f} {action.name:10s} {reason} | {others}"
    )


def run(env_name: str, policy_name: str, episodes: int, seed0: int, trace: bool) -> Summary:
    env = make_env(env_name)
    observer = OracleObserver(env)
    started = time.perf_counter()
    results: list[EpisodeResult] = []
    for k in range(episodes):
        policy = POLICIES[policy_name](seed0 + k)
        result = run_episode(env, observer, policy, seed0 + k, trace=trace)
        results.append(result)
        crashes = sum(r.crashed for r in results)
        print(
            f"\r{env_name:10s} {policy_name:13s} episode {k + 1}/{episodes} crashes {crashes}",
            end="",
            file=sys.stderr,
            flush=True,
        )
        if result.crashed and trace:
            print(f"\n  crash at seed {result.seed}:", file=sys.stderr)
            for line in result.crash_trace:
                print(f"    {line}", file=sys.stderr)
    print(file=sys.stderr)
    env.close()
    wall = time.perf_counter() - started
    steps = sum(r.steps for r in results)
    return Summary(
        env=env_name,
        policy=policy_name,
        episodes=episodes,
        success_rate=sum(not r.crashed for r in results) / episodes,
        mean_speed=sum(r.mean_speed * r.steps for r in results) / max(steps, 1),
        lane_changes_per_min=sum(r.lane_changes for r in results) / max(steps / 60.0, 1e-9),
        wall_s=wall,
        crashed_seeds=[r.seed for r in results if r.crashed],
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
