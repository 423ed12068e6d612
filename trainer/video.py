"""MP4 videos of evaluation episodes, rendered offscreen.

:class:`EpisodeRecorder` collects the frames of one episode of an env made with
``make_env(config, render_mode="rgb_array")``: one after ``reset`` and, through highway-env's
video-recorder hook, one per simulation step while an action runs (``simulation_frequency``
frames per decision), so at 15 fps the video of ``highway-v0`` (15 Hz) plays in real time and
that of ``highway-fast-v0`` (5 Hz) three times faster. Where the hook is missing, it falls back
to one frame per decision. :func:`write_mp4` encodes the frames with imageio-ffmpeg (H.264, the
ffmpeg binary comes with the wheel).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

MACRO_BLOCK = 16  # [px] H.264 wants frame sides divisible by this; frames are padded up to it


@dataclass
class VideoConfig:
    """How the chosen episodes are filmed."""

    fps: int = 15  # [frames/s] of the MP4
    caption: bool = True  # draw "policy  seed  t  action" in the top-left corner
    quality: int = 7  # imageio-ffmpeg's 0..10 (10 = best, biggest)

    def __post_init__(self) -> None:
        if self.fps < 1:
            raise ValueError(f"fps must be >= 1, got {self.fps}")
        if not 0 <= self.quality <= 10:
            raise ValueError(f"quality must be in 0..10, got {self.quality}")


class EpisodeRecorder:
    """Frames of one episode of an ``rgb_array`` env, with an optional caption per frame."""

    def __init__(self, env: Any, title: str, config: VideoConfig | None = None) -> None:
        self.env = env.unwrapped
        if getattr(env, "render_mode", None) != "rgb_array":
            raise ValueError(
                f"an EpisodeRecorder needs an env made with render_mode='rgb_array', "
                f"got render_mode={getattr(env, 'render_mode', None)!r}"
            )
        self.title = title
        self.config = config or VideoConfig()
        self.frames: list[np.ndarray] = []
        self.caption = ""
        self._font: Any = None
        # highway-env calls ``_capture_frame()`` of its "record video wrapper" at every
        # intermediate simulation step of an action; this object plays that part.
        if hasattr(self.env, "set_record_video_wrapper"):
            self.env.set_record_video_wrapper(self)

    # -- highway-env's hook -------------------------------------------------------------------
    frames_per_sec: float = 0.0  # set by highway-env's set_record_video_wrapper; unused

    def _capture_frame(self) -> None:
        self.capture()

    # -- API ----------------------------------------------------------------------------------
    def capture(self, caption: str | None = None) -> None:
        """Render the env's current state into the next frame."""
        if caption is not None:
            self.caption = caption
        frame = self.env.render()
        viewer = getattr(self.env, "viewer", None)
        if viewer is not None and not getattr(viewer, "enabled", True):
            # highway-env's viewer draws nothing when SDL_VIDEODRIVER=dummy (a usual setting
            # on headless machines), and its frames are black; offscreen frames need no
            # display, so it draws them all the same.
            viewer.enabled = True
            frame = self.env.render()
        if frame is None:
            raise RuntimeError("env.render() returned no frame; is render_mode 'rgb_array'?")
        self.frames.append(self._annotate(np.asarray(frame, dtype=np.uint8)))

    def _annotate(self, frame: np.ndarray) -> np.ndarray:
        if not self.config.caption:
            return frame
        text = f"{self.title}  {self.caption}".strip()
        try:
            # Pillow, not pygame: pygame's font module, once initialised, turns the frames of
            # a later highway-env viewer black after an earlier env's close() ran pygame.quit().
            from PIL import Image, ImageDraw, ImageFont

            if self._font is None:
                self._font = ImageFont.load_default()
            image = Image.fromarray(frame)
            draw = ImageDraw.Draw(image)
            left, top, right, bottom = draw.textbbox((6, 4), text, font=self._font)
            draw.rectangle((left - 2, top - 2, right + 2, bottom + 2), fill=(255, 255, 255))
            draw.text((6, 4), text, fill=(0, 0, 0), font=self._font)
        except Exception as exc:  # a caption is a bonus; never lose the video for it
            log.debug("no caption (%s: %s)", type(exc).__name__, exc)
            self.config.caption = False
            return frame
        return np.asarray(image, dtype=np.uint8)

    def save(self, path: Path) -> Path:
        return write_mp4(self.frames, path, fps=self.config.fps, quality=self.config.quality)


def _pad(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    dh, dw = -h % MACRO_BLOCK, -w % MACRO_BLOCK
    if dh == 0 and dw == 0:
        return frame
    return np.pad(frame, ((0, dh), (0, dw), (0, 0)), constant_values=255)


def write_mp4(frames: list[np.ndarray], path: Path, fps: int = 15, quality: int = 7) -> Path:
    """Encode RGB ``frames`` (all the same size) into an H.264 MP4 at ``path``."""
    if not frames:
        raise ValueError(f"no frames to write to {path}")
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = imageio.get_writer(
        str(path),
        format="FFMPEG",
        mode="I",
        fps=fps,
        codec="libx264",
        quality=quality,
        pixelformat="yuv420p",
        macro_block_size=1,  # the frames are padded here, so imageio need not resize them
        ffmpeg_log_level="error",
    )
    try:
        for frame in frames:
            writer.append_data(_pad(frame))
    finally:
        writer.close()
    log.info("wrote %s (%d frames at %d fps)", path, len(frames), fps)
    return path
