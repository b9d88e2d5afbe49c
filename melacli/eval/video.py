"""``mela eval --video``: an episode rendered headless, with the gate's expert weights beside it.

The episode is replayed with rendering on (same seed, so the same episode as in the traces).
For gated policies (MELA, MoE) a panel is composed to the right of each frame: the current
expert weights as bars (top) and every weight over the whole episode as stacked areas with a
cursor at the frame's time (bottom). Matplotlib (Agg) draws the static parts once; bars and
cursor are painted into the RGB array per frame, so a frame costs a copy, not a redraw.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from melacli.errors import MelaError

COLORS = np.array(
    [
        [31, 119, 180],
        [255, 127, 14],
        [44, 160, 44],
        [214, 39, 40],
        [148, 103, 189],
        [140, 86, 75],
        [227, 119, 194],
        [127, 127, 127],
        [188, 189, 34],
        [23, 190, 207],
    ],
    dtype=np.uint8,
)


class GatePanel:
    """An (H, W, 3) panel of gate weights ``gate`` (T, N) at times ``time`` (T,) s."""

    def __init__(self, time: np.ndarray, gate: np.ndarray, height: int, width: int) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        self.time, self.gate = np.asarray(time), np.asarray(gate)
        n = self.gate.shape[1]
        dpi = 100
        fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi)
        self.ax_bar = fig.add_axes((0.17, 0.58, 0.78, 0.34))
        self.ax_bar.set_xlim(-0.5, n - 0.5)
        self.ax_bar.set_ylim(0, 1)
        self.ax_bar.set_xticks(range(n), [str(i + 1) for i in range(n)], fontsize=6)
        self.ax_bar.tick_params(labelsize=6)
        self.ax_bar.set_title("expert weights", fontsize=7)
        ax = fig.add_axes((0.17, 0.1, 0.78, 0.36))
        cols = COLORS[np.arange(n) % len(COLORS)] / 255.0
        ax.stackplot(self.time, self.gate.T, colors=cols, linewidth=0)
        ax.set_xlim(float(self.time[0]), float(self.time[-1]) if len(self.time) > 1 else 1.0)
        ax.set_ylim(0, 1)
        ax.set_xlabel("time (s)", fontsize=6)
        ax.tick_params(labelsize=6)
        self.ax_time = ax
        fig.canvas.draw()
        self.background = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        self.h = self.background.shape[0]
        # pixel boxes (rows from the top) of each bar slot and the time axis
        self._bars = []
        for i in range(n):
            x0, y0 = self.ax_bar.transData.transform((i - 0.35, 0.0))
            x1, y1 = self.ax_bar.transData.transform((i + 0.35, 1.0))
            self._bars.append((int(x0), int(x1), self.h - int(y0), self.h - int(y1)))
        self._time_box = ax.transData, ax.get_window_extent()
        plt.close(fig)
        self.n = n

    def frame(self, k: int) -> np.ndarray:
        """The panel for trace row ``k`` (clipped to the trace)."""
        img = self.background.copy()
        k = int(np.clip(k, 0, len(self.time) - 1))
        w = self.gate[k]
        for i, (x0, x1, y_bot, y_top) in enumerate(self._bars):
            top = int(round(y_bot - (y_bot - y_top) * float(np.clip(w[i], 0, 1))))
            img[top:y_bot, x0:x1] = COLORS[i % len(COLORS)]
        trans, box = self._time_box
        x, _ = trans.transform((float(self.time[k]), 0.0))
        xi = int(np.clip(x, box.x0, box.x1 - 1))
        img[self.h - int(box.y1) : self.h - int(box.y0), max(0, xi - 1) : xi + 1] = 0
        return img


def compose(frames: list[np.ndarray], panel: GatePanel | None) -> list[np.ndarray]:
    """Frames with the panel to their right (frame ``j`` shows trace row ``j - 1``)."""
    if panel is None:
        return frames
    return [np.concatenate([f, panel.frame(j - 1)], axis=1) for j, f in enumerate(frames)]


def render_video(
    path: Path,
    scenario: Any,
    params: Any,
    policy: Any,
    seed: int,
    episode: int = 0,
    width: int = 320,
    height: int = 240,
) -> Path:
    """Replay ``episode`` of ``scenario`` with rendering and write an MP4 to ``path``."""
    import mujoco

    from melacli.eval.rollout import run_episode
    from melacli.render import write_video

    try:
        res = run_episode(scenario, params, policy, seed, episode, True, width, height)
    except mujoco.FatalError as e:
        raise MelaError(
            f"--video: OpenGL failed ({e}); on a headless machine set MUJOCO_GL=egl or osmesa"
        ) from None
    panel = None
    gate = res.trace.data.get("gate")
    if gate is not None and len(gate):
        panel = GatePanel(res.trace["time"], gate, height, max(200, width * 3 // 4))
    return write_video(path, compose(res.frames, panel), fps=25)
