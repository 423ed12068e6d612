"""The episode ``make demo`` drives (:mod:`trainer.demo`, steps 2 and 3): one seeded
``highway-v0`` episode in which every decision is the oracle's ``POST /recommend`` answer,
printed as a step table, and the picture strip of its frames."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import highway_env  # noqa: F401  (registers the envs)
import numpy as np

from trainer.client import OracleClient
from trainer.observation import OracleObserver

# The heuristic benchmark's setting (see BENCHMARKS.md): dense 4-lane traffic, target speeds
# widened to 5…32 m/s so a careful driver can slow down behind slower traffic.
DEMO_CONFIG: dict[str, Any] = {
    "lanes_count": 4,
    "vehicles_density": 1.5,
    "duration": 30,  # [s] = decisions at policy_frequency 1
    "ego_spacing": 2,
    "action": {"type": "DiscreteMetaAction", "target_speeds": np.linspace(5, 32, 9).tolist()},
}


FRAME_EVERY = 5  # [decisions] between the frames of the picture strip


def ego_view(env: Any) -> dict[str, Any]:
    """The ego's lane and speed, the bumper-to-bumper gap to the vehicle ahead in its lane and
    the time to collision at constant speeds (None: no vehicle ahead, or not closing), as the
    simulator has them: highway-env's lane index, neighbours and lengths."""
    base = env.unwrapped
    ego = base.vehicle
    leader, _ = base.road.neighbour_vehicles(ego, ego.lane_index)
    gap = ttc = None
    if leader is not None:
        gap = float(ego.lane_distance_to(leader)) - (ego.LENGTH + leader.LENGTH) / 2
        closing = float(ego.speed - leader.speed)
        ttc = max(gap, 0.0) / closing if closing > 1e-6 else None
    return {"lane": int(ego.lane_index[2]), "speed": float(ego.speed), "gap": gap, "ttc": ttc}


def drive(
    client: OracleClient, seed: int, show: bool, steps: int, frames: list[Any] | None = None
) -> list[dict[str, Any]]:
    """One episode driven by the oracle; appends (frame, caption) pairs to ``frames``."""
    config = {**DEMO_CONFIG, "offscreen_rendering": True}
    env = gym.make(
        "highway-v0", config=config, render_mode="rgb_array" if frames is not None else None
    )
    env.reset(seed=seed)
    observer = OracleObserver(env)
    rows: list[dict[str, Any]] = []
    last: str | None = None
    if show:
        print(
            f"{'t[s]':>4} {'lane':>4} {'speed':>6} {'gap ahead':>9} {'TTC':>6}  "
            f"{'action':<10} {'source':<9} {'ms':>6}  why"
        )
    for t in range(steps):
        body = observer.observe(last)
        ego = ego_view(env)
        rec = client.recommend(body)
        row = {
            "t": t,
            "lane": ego["lane"],
            "speed": round(ego["speed"], 2),
            "gap_ahead": None if ego["gap"] is None else round(ego["gap"], 1),
            "ttc": None if ego["ttc"] is None else round(ego["ttc"], 1),
            "action": rec["label"],
            "source": rec["source"],
            "latency_ms": round(rec["latency_ms"], 3),
            "rationale": rec.get("rationale") or "",
        }
        if frames is not None and t % FRAME_EVERY == 0:
            caption = f"t = {t} s   lane {ego['lane']}   {ego['speed']:.1f} m/s   -> {rec['label']}"
            frames.append((env.render(), caption))
        _, _, terminated, truncated, info = env.step(rec["action"])
        row["crashed"] = bool(info.get("crashed", False))
        rows.append(row)
        last = rec["label"]
        if show:
            gap = "-" if row["gap_ahead"] is None else f"{row['gap_ahead']:.0f} m"
            ttc = "-" if row["ttc"] is None else f"{row['ttc']:.1f}s"
            why = row["rationale"][:60]
            print(
                f"{t:>4} {row['lane']:>4} {row['speed']:>6.1f} {gap:>9} {ttc:>6}  "
                f"{row['action']:<10} {row['source']:<9} {row['latency_ms']:>6.2f}  {why}"
            )
        if terminated or truncated:
            break
    env.close()
    return rows


def save_strip(frames: list[Any], path: Path) -> bool:
    """Stack the frames with their captions into one PNG; False when it cannot be drawn.
    Pillow draws it, and nothing of pygame's or the process's environment is changed (an
    ``SDL_VIDEODRIVER=dummy`` set here made every later highway-env viewer draw black)."""
    try:
        from PIL import Image, ImageDraw, ImageFont

        font = ImageFont.load_default()
        height, width = frames[0][0].shape[:2]
        strip = Image.new("RGB", (width, (height + 4) * len(frames)), (255, 255, 255))
        for i, (frame, caption) in enumerate(frames):
            image = Image.fromarray(np.ascontiguousarray(frame, dtype=np.uint8))
            draw = ImageDraw.Draw(image)
            left, top, right, bottom = draw.textbbox((6, 6), caption, font=font)
            draw.rectangle((left - 2, top - 2, right + 2, bottom + 2), fill=(255, 255, 255))
            draw.text((6, 6), caption, fill=(0, 0, 0), font=font)
            strip.paste(image, (0, i * (height + 4)))
        strip.save(path)
        return True
    except Exception as exc:  # a picture is a bonus; never fail the demo for it
        print(f"  (no picture: {type(exc).__name__}: {exc})")
        return False
