"""Gait metrics and the footfall (gait) diagram of a locomotion episode (fig. S2B).

All inputs are per policy step (25 Hz) rows of an evaluation trace:

- **contact-phase correlation**: Pearson correlation of the feet's contact signals (1 in
  contact, 0 in the air). A trot has the diagonal pairs (FL, HR) and (FR, HL) in phase
  (``diagonal_corr`` near +1) and the two diagonals in anti-phase (``anti_corr``, the mean over
  the four cross-diagonal pairs, near -1). A foot that never lifts has no defined correlation
  (NaN).
- **stride period** (s): the median time between successive touchdowns (an air-to-contact
  edge) of the same foot, over all feet; the reference trot's period is 0.6 s.
- **cadence** (s): the gait's period, from each foot's contact signal: the lag of the first
  peak of its autocorrelation between 0.2 and 2 s that reaches 80 % of the highest peak there
  (and 0.2), refined by a parabola through the peak and its neighbours, averaged over the
  feet. Unlike the stride period it is not shortened by a foot that touches down twice in one
  cycle (a stumble or scuff in swing).
- **touchdowns per stride**: touchdowns of each foot per cadence period (1 in a clean trot),
  averaged over the front (``touchdowns_front``) and the hind feet (``touchdowns_hind``).
- **duty factor**: the share of rows each foot is in contact, averaged over the feet.
- **swing apex** (m, ``swing_apex_m``): the median over every swing (a run of rows in the air
  between two rows in contact) of how high the foot's sole rises above where it left the
  ground: the clearance a step edge must stay under. Sampled at the policy rate, so a short
  swing's apex may be missed by a few millimetres. The reference trot lifts by
  ``env.gait.swing_height`` (0.08 m); a foot that never lifts gives NaN.
- **heading drift** (deg): the wrapped change of yaw from the first to the last row.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

FEET = ("FL", "FR", "HL", "HR")
DIAGONALS = ((0, 3), (1, 2))
"""Feet that move together in a trot: (FL, HR) and (FR, HL)."""
CROSS = ((0, 1), (0, 2), (3, 1), (3, 2))
"""Pairs of feet on different diagonals."""


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.astype(np.float64), b.astype(np.float64)
    sa, sb = a.std(), b.std()
    if sa < 1e-9 or sb < 1e-9:
        return float("nan")
    return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))


def contact_correlations(contact: np.ndarray) -> tuple[float, float]:
    """(diagonal_corr, anti_corr) of a (T, 4) contact array (order FL FR HL HR)."""
    c = np.asarray(contact, dtype=bool)
    diag = [_corr(c[:, i], c[:, j]) for i, j in DIAGONALS]
    cross = [_corr(c[:, i], c[:, j]) for i, j in CROSS]
    return float(np.mean(diag)), float(np.mean(cross))


def stride_period(contact: np.ndarray, dt: float) -> float:
    """Median time (s) between touchdowns of the same foot; NaN without two touchdowns."""
    c = np.asarray(contact, dtype=bool)
    gaps: list[float] = []
    for f in range(c.shape[1]):
        down = np.flatnonzero(~c[:-1, f] & c[1:, f]) + 1
        gaps += (np.diff(down) * dt).tolist()
    return float(np.median(gaps)) if gaps else float("nan")


def _acf_period(x: np.ndarray, dt: float, lo: float = 0.2, hi: float = 2.0) -> float:
    """Period (s) of one contact signal (T,) from its autocorrelation; NaN when aperiodic."""
    x = x.astype(np.float64) - x.mean()
    n = len(x)
    if n < 3 or x.var() < 1e-12:
        return float("nan")
    r = np.correlate(x, x, "full")[n - 1 :] / (x.var() * np.arange(n, 0, -1))
    k_lo, k_hi = max(1, math.ceil(lo / dt)), min(n - 2, math.floor(hi / dt))
    peaks = [
        k for k in range(k_lo, k_hi + 1) if r[k] > 0.2 and r[k] >= r[k - 1] and r[k] >= r[k + 1]
    ]
    if not peaks:
        return float("nan")
    top = max(r[k] for k in peaks)
    k = next(k for k in peaks if r[k] >= 0.8 * top)  # not a partial match (a double tap)
    den = r[k - 1] - 2.0 * r[k] + r[k + 1]
    shift = 0.5 * (r[k - 1] - r[k + 1]) / den if den < 0 else 0.0
    return float((k + shift) * dt)


def cadence(contact: np.ndarray, dt: float) -> float:
    """Mean over the feet of :func:`_acf_period` of each foot's contact (T, 4); NaN if none."""
    c = np.asarray(contact, dtype=bool)
    periods = [p for f in range(c.shape[1]) if np.isfinite(p := _acf_period(c[:, f], dt))]
    return float(np.mean(periods)) if periods else float("nan")


def touchdowns_per_stride(contact: np.ndarray, dt: float, period: float) -> np.ndarray:
    """(4,) touchdowns of each foot per ``period`` (s) over the episode (NaN if no period)."""
    c = np.asarray(contact, dtype=bool)
    if not np.isfinite(period) or period <= 0 or len(c) < 2:
        return np.full(c.shape[1], np.nan)
    downs = (~c[:-1] & c[1:]).sum(axis=0)
    return downs / ((len(c) - 1) * dt / period)


def swing_apex(contact: np.ndarray, foot_height: np.ndarray) -> float:
    """Median apex (m) of every swing over its lift-off height; NaN without a swing.

    Args:
        contact: (T, 4) bool, feet in contact; foot_height: (T, 4) sole heights (m).
    """
    c = np.asarray(contact, dtype=bool)
    h = np.asarray(foot_height, dtype=np.float64)
    apexes = []
    for f in range(c.shape[1]):
        lift = np.flatnonzero(c[:-1, f] & ~c[1:, f])  # last row in contact before a swing
        land = np.flatnonzero(~c[:-1, f] & c[1:, f]) + 1  # first row in contact after it
        for a in lift:
            after = land[land > a]
            if len(after):
                apexes.append(h[a + 1 : after[0], f].max() - h[a, f])
    return float(np.median(apexes)) if apexes else float("nan")


def heading_drift_deg(yaw: np.ndarray) -> float:
    """Wrapped yaw change (deg) from the first to the last row."""
    if len(yaw) < 2:
        return 0.0
    d = float(yaw[-1] - yaw[0])
    return math.degrees(math.atan2(math.sin(d), math.cos(d)))


def gait_metrics(
    contact: np.ndarray, yaw: np.ndarray, dt: float, foot_height: np.ndarray | None = None
) -> dict[str, float]:
    """Every metric of the module docstring for one episode (the swing apex only with
    ``foot_height``: traces written before it was recorded have none)."""
    c = np.asarray(contact, dtype=bool)
    diag, anti = contact_correlations(c) if len(c) > 1 else (float("nan"), float("nan"))
    period = cadence(c, dt) if len(c) > 1 else float("nan")
    td = touchdowns_per_stride(c, dt, period) if len(c) > 1 else np.full(4, np.nan)
    return {
        "diagonal_corr": diag,
        "anti_corr": anti,
        "stride_period_s": stride_period(c, dt) if len(c) > 1 else float("nan"),
        "cadence_s": period,
        "touchdowns_front": float(td[:2].mean()),
        "touchdowns_hind": float(td[2:].mean()),
        "duty_factor": float(c.mean()) if c.size else float("nan"),
        "heading_drift_deg": heading_drift_deg(np.asarray(yaw, dtype=np.float64)),
    } | ({} if foot_height is None else {"swing_apex_m": swing_apex(c, foot_height)})


def plot_footfall(
    path: Path,
    contact: np.ndarray,
    time: np.ndarray,
    title: str = "",
    window_s: float | None = 4.0,
    info: dict[str, Any] | None = None,
) -> Path:
    """Write a footfall diagram: one row per foot, a bar where it touches the ground.

    ``contact`` (T, 4) bool, ``time`` (T,) s. ``window_s`` shows the last that many seconds
    (None: all). Written atomically (a temporary file, then renamed).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = np.asarray(contact, dtype=bool)
    t = np.asarray(time, dtype=np.float64)
    if window_s is not None and len(t) and t[-1] - t[0] > window_s:
        keep = t >= t[-1] - window_s
        c, t = c[keep], t[keep]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.04
    fig, ax = plt.subplots(figsize=(8, 2.4))
    for row in range(len(FEET)):
        on = c[:, row]
        starts = np.flatnonzero(on & ~np.r_[False, on[:-1]])
        ends = np.flatnonzero(on & ~np.r_[on[1:], False])
        spans = [(t[s] - dt / 2, t[e] - t[s] + dt) for s, e in zip(starts, ends)]
        ax.broken_barh(spans, (len(FEET) - 1 - row - 0.35, 0.7), facecolors="0.15")
    ax.set_yticks(range(len(FEET)))
    ax.set_yticklabels(FEET[::-1])
    ax.set_xlabel("time (s)")
    if len(t):
        ax.set_xlim(t[0] - dt, t[-1] + dt)
    if info:
        title = f"{title}  " + "  ".join(f"{k} {v}" for k, v in info.items())
    ax.set_title(title.strip(), fontsize=9)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
