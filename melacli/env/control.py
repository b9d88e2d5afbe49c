"""Action path: [-1, 1] actions -> joint references -> Butterworth low-pass -> the PD servo.

The interpolation to 1 kHz with a speed limit happens inside MuJoCo (integrator actuators,
see robots/jueying/jueying.xml); :func:`reference_rate` gives the ctrl that reaches a target in
one policy period.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import signal

from melacli.env import robot
from melacli.env.config import ActionConfig


@dataclass(frozen=True)
class ActionMap:
    """The affine map between actions a in [-1, 1]^12 and joint references q (rad).

    ``q = low + (a + 1) / 2 * (high - low)``; ``low`` and ``high`` are (12,) in rad. Built from
    an :class:`ActionConfig` by :meth:`from_config`; stored in every run folder and export as
    ``action.low_rad`` / ``action.high_rad``.
    """

    low: np.ndarray
    high: np.ndarray
    mapping: str = "joint-range"

    @classmethod
    def from_config(cls, cfg: ActionConfig | dict[str, Any] | None) -> ActionMap:
        """The map of ``cfg``; ``None`` is the default config."""
        if not isinstance(cfg, ActionConfig):
            cfg = ActionConfig.model_validate(cfg or {})
        if cfg.mapping == "joint-range":
            return cls(robot.ACTION_LOW.copy(), robot.ACTION_HIGH.copy(), "joint-range")
        half = np.tile(np.asarray(cfg.box_rad, dtype=np.float64), len(robot.LEGS))
        low = np.maximum(robot.STANCE - half, robot.ACTION_LOW)
        high = np.minimum(robot.STANCE + half, robot.ACTION_HIGH)
        return cls(low, high, "stance-box")

    @classmethod
    def from_bounds(cls, low: Any, high: Any, mapping: str = "custom") -> ActionMap:
        """A map from stored (12,) bounds (a run folder's or an export's meta)."""
        lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        if lo.shape != (12,) or hi.shape != (12,) or not np.all(hi > lo):
            raise ValueError("action bounds must be two (12,) vectors with high > low")
        return cls(lo, hi, mapping)

    @property
    def mid(self) -> np.ndarray:
        """(12,) the reference of a = 0 (rad)."""
        return (self.high + self.low) / 2

    @property
    def half(self) -> np.ndarray:
        """(12,) rad per unit of action."""
        return (self.high - self.low) / 2

    def to_reference(self, action: np.ndarray) -> np.ndarray:
        """(..., 12) actions (clipped to [-1, 1]) -> joint references (rad)."""
        return self.low + (np.clip(action, -1.0, 1.0) + 1.0) * 0.5 * (self.high - self.low)

    def to_action(self, q: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`to_reference` (not clipped)."""
        return 2.0 * (np.asarray(q) - self.low) / (self.high - self.low) - 1.0


class ActionFilter:
    """First-order Butterworth low-pass applied per joint at the policy rate.

    y_k = b0 x_k + b1 x_{k-1} - a1 y_{k-1}; coefficients from ``scipy.signal.butter``.

    Args:
        cutoff_hz: -3 dB frequency (Hz).
        sample_hz: rate at which references arrive (the policy rate, Hz).
        dim: number of channels (12 joints).
    """

    def __init__(self, cutoff_hz: float, sample_hz: float, dim: int = 12) -> None:
        if not 0 < cutoff_hz < sample_hz / 2:
            raise ValueError(
                f"env.filter_cutoff_hz: {cutoff_hz} Hz must lie in (0, {sample_hz / 2}) "
                f"(below the Nyquist rate of the {sample_hz} Hz policy)"
            )
        b, a = signal.butter(1, cutoff_hz, btype="low", fs=sample_hz)
        self.b = b.astype(np.float64)
        self.a = a.astype(np.float64)
        self.dim = dim
        self._b0, self._b1, self._a1 = float(self.b[0]), float(self.b[1]), float(self.a[1])
        self._x = np.zeros(dim)
        self._y = np.zeros(dim)

    def reset(self, value: np.ndarray) -> None:
        """Start at steady state on ``value`` (12,)."""
        self._x = np.array(value, dtype=np.float64)
        self._y = np.array(value, dtype=np.float64)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Filter one sample ``x`` (12,); returns the filtered (12,)."""
        y = self._b0 * x + self._b1 * self._x - self._a1 * self._y
        self._x = np.array(x, dtype=np.float64)
        self._y = y
        return y.copy()

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        return self._x.copy(), self._y.copy()

    def gain_at(self, freq_hz: float, sample_hz: float) -> float:
        """Magnitude response |H(e^{jw})| at ``freq_hz``."""
        _, h = signal.freqz(self.b, self.a, worN=[freq_hz], fs=sample_hz)
        return float(np.abs(h[0]))


def reference_rate(
    target: np.ndarray, current: np.ndarray, period_s: float, limit: float
) -> np.ndarray:
    """Reference rate (rad/s) that moves ``current`` to ``target`` in ``period_s``, clipped to
    +-``limit`` (the joint speed limit)."""
    return np.clip((target - current) / period_s, -limit, limit)
