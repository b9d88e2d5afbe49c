"""Headless rendering and video files (MP4 via imageio-ffmpeg, GIF via Pillow)."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np

from melacli.errors import MelaError


def ensure_headless_gl() -> None:
    """Choose an off-screen OpenGL backend before mujoco is imported (EGL unless set)."""
    if "MUJOCO_GL" not in os.environ and sys.platform.startswith("linux"):
        if not os.environ.get("DISPLAY"):
            os.environ["MUJOCO_GL"] = "egl"
            os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def write_video(path: Path, frames: list[np.ndarray], fps: float) -> Path:
    """Write ``frames`` (each (H, W, 3) uint8) to ``path`` (.mp4 or .gif), atomically."""
    if not frames:
        raise MelaError("video: no frames to write")
    import imageio.v3 as iio

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise MelaError(f"--out: '{path}' must end in .mp4 or .gif")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{suffix}")
    if suffix == ".mp4":
        iio.imwrite(tmp, np.stack(frames), fps=fps, codec="libx264", macro_block_size=8)
    else:
        iio.imwrite(tmp, np.stack(frames), duration=1000.0 / fps, loop=0)
    os.replace(tmp, path)
    return path
