"""Frames that are drawn: the recorder films highway-env under ``SDL_VIDEODRIVER=dummy`` (the
usual headless setting, with which highway-env's viewer draws nothing), and the demo's strip
leaves the process's environment as it found it (it once set that variable, and every video
filmed later in the process was black: the CI runs of 728d8d2 and ba1912c)."""

from __future__ import annotations

import os

import numpy as np
import pytest

from trainer.demo_episode import save_strip
from trainer.envs import EnvConfig, make_env
from trainer.video import EpisodeRecorder, VideoConfig

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def film(steps: int) -> list[np.ndarray]:
    env = make_env(EnvConfig(), render_mode="rgb_array")
    try:
        env.reset(seed=7)
        recorder = EpisodeRecorder(env, "test", VideoConfig(caption=False))
        recorder.capture()
        for _ in range(steps):
            env.step(1)
        return recorder.frames
    finally:
        env.close()


@pytest.mark.parametrize("driver", ["dummy", "offscreen", None])
def test_the_frames_are_drawn_whatever_the_sdl_driver(monkeypatch, driver) -> None:
    if driver is None:
        monkeypatch.setenv("SDL_VIDEODRIVER", "")  # recorded, so that the test's end restores it
        monkeypatch.delenv("SDL_VIDEODRIVER")
    else:
        monkeypatch.setenv("SDL_VIDEODRIVER", driver)
    frames = film(steps=2)
    assert len(frames) > 2  # the first, and the intermediate simulation steps
    for frame in frames:
        assert frame.dtype == np.uint8 and frame.ndim == 3
        assert frame.mean() > 60, "a black frame"  # grey road, white margins, cars
        assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 5


def test_the_strip_is_a_png_and_the_environment_is_left_alone(tmp_path, monkeypatch) -> None:
    monkeypatch.delenv("SDL_VIDEODRIVER", raising=False)
    frames = film(steps=1)[:2]
    before = dict(os.environ)
    path = tmp_path / "episode.png"
    assert save_strip([(f, f"t = {i} s") for i, f in enumerate(frames)], path)
    assert dict(os.environ) == before
    assert path.read_bytes()[:8] == PNG_SIGNATURE
    from PIL import Image

    with Image.open(path) as strip:
        height, width = frames[0].shape[:2]
        assert strip.size == (width, 2 * (height + 4))


def test_a_headless_machine_gets_the_offscreen_driver_and_a_chosen_one_is_kept(monkeypatch) -> None:
    # SDL left to choose tries Wayland first and prints "XDG_RUNTIME_DIR is invalid or not set"
    # on every headless run; make_env picks the offscreen driver, with which frames are drawn.
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "SDL_VIDEODRIVER"):
        monkeypatch.setenv(name, "")  # recorded, so that the test's end restores them
        monkeypatch.delenv(name)
    frames = film(steps=1)
    assert os.environ["SDL_VIDEODRIVER"] == "offscreen"
    assert frames[0].mean() > 60, "a black frame"
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    film(steps=0)
    assert os.environ["SDL_VIDEODRIVER"] == "dummy"
