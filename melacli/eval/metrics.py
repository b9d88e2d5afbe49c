"""Episode traces and the evaluation metrics computed from them (all per policy step, 25 Hz).

A :class:`Trace` holds one row per policy step, recorded *after* the step (row ``k`` is the state
at ``time[k] = (k + 1) / policy_hz`` s). The definitions below are what ``mela eval`` reports and
what the scenarios' success rules use; every threshold is a module constant.

Definitions (``dt`` = policy period, 0.04 s):

- **upright** (per row): tilt < ``UPRIGHT_TILT_DEG`` (30 deg) and trunk height above the ground
  >= ``UPRIGHT_HEIGHT_FRAC`` (80 %) of the target height (0.48 m); the ground is the surface
  under the trunk or, if lower, the mean of those under the four feet (a trunk over a slab
  between the feet still counts).
- **fallen** (per row): tilt > ``FALLEN_TILT_DEG`` (60 deg) or the trunk geom touches the world.
- **falls**: times the robot becomes *fallen* after having been *upright* (since the start or
  its last fall); starting an episode in a fall pose is not a fall.
- **time to restore posture** (s), after a disturbance at ``t_d``: consider rows with
  ``time >= t_d``. If every one of them is upright the posture was never lost and the time is
  0. Otherwise, from the first row that is not upright, find the first row ``i`` that starts a
  run of upright rows lasting ``RESTORE_HOLD_S`` (0.2 s); the time is ``time[i] - t_d``. None if
  that never happens.
- **time to resume trotting** (s), from the restore instant ``t_r``: the earlier of
  (a) the trot contact pattern: the first row at or after ``t_r`` where a diagonal pair
  dominates (both of its feet in contact, at most one foot of the other pair), then the first
  later row where the *other* pair dominates: the alternation completes there;
  (b) forward speed recovered: the first row whose trailing one-gait-period mean of the forward
  speed (heading frame), over rows at or after ``t_r`` only, reaches ``RESUME_SPEED_FRAC`` (50 %)
  of the reference speed. The time is that row's ``time - t_r``; None if neither happens.
- **fall recovery** (per fall, any scenario): each fall row ``t_f`` is taken as a disturbance:
  the time to restore posture from ``t_f``, then the time to resume trotting from that restore;
  an episode reports the medians over its falls and the share of falls recovered.
- **torque saturation share**: fraction of (joint, policy-step) samples with
  ``|tau| >= 0.99 * limit``; the torque is the actuator force at the end of each 40 ms step.
- **peak roll / pitch** (deg): max of ``|roll|`` and ``|pitch|``, over the episode, or from the
  first upright row on if the episode starts in a fall pose (its start pose is not a peak).
- **heading error** (deg): ``|wrap(yaw - atan2(goal - base))|`` averaged over rows farther than
  ``HEADING_MIN_DIST_M`` (0.3 m) from the goal. **distance error** (m): mean ``|goal - base|``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

UPRIGHT_TILT_DEG = 30.0
UPRIGHT_HEIGHT_FRAC = 0.8
FALLEN_TILT_DEG = 60.0
RESTORE_HOLD_S = 0.2
RESUME_SPEED_FRAC = 0.5
SATURATION_FRAC = 0.99
HEADING_MIN_DIST_M = 0.3

TRACE_FIELDS: dict[str, tuple[str, str]] = {
    "time": ("(T,)", "s, end of each policy step"),
    "base_pos": ("(T, 3)", "trunk position in the world, m"),
    "base_quat": ("(T, 4)", "trunk orientation, quaternion wxyz"),
    "base_lin_vel": ("(T, 3)", "trunk linear velocity in the world, m/s"),
    "base_ang_vel": ("(T, 3)", "trunk angular velocity in the body frame, rad/s"),
    "rpy": ("(T, 3)", "roll, pitch, yaw of the trunk, rad"),
    "tilt": ("(T,)", "angle between trunk z axis and world z, rad"),
    "ground": (
        "(T,)",
        "the surface under the trunk or the feet's mean if lower (rays), m",
    ),
    "height": ("(T,)", "trunk height above that ground, m"),
    "forward_speed": ("(T,)", "trunk velocity along the heading, m/s"),
    "yaw_rate": ("(T,)", "yaw rate about world z, rad/s"),
    "joint_pos": ("(T, 12)", "joint positions, rad, order robot.JOINT_NAMES"),
    "joint_vel": ("(T, 12)", "joint velocities, rad/s"),
    "action": ("(T, 12)", "policy action in [-1, 1]"),
    "reference": ("(T, 12)", "filtered joint reference of the step, rad"),
    "torque": ("(T, 12)", "actuator torque at the end of the step, Nm"),
    "foot_contact": ("(T, 4)", "feet touching the world, bool, order FL FR HL HR"),
    "foot_height": (
        "(T, 4)",
        "foot sole heights above the floor plane z = 0, m, order FL FR HL HR",
    ),
    "foot_pos": ("(T, 4, 3)", "foot sphere centres in the world, m, order FL FR HL HR"),
    "body_contact": ("(T,)", "a non-foot robot geom touches the world, bool"),
    "trunk_contact": ("(T,)", "the trunk geom touches the world, bool"),
    "reward": ("(T,)", "task reward of the step, in [0, 1]"),
    "goal": ("(T, 2)", "goal / target position in the world, m"),
    "gate": ("(T, N)", "gate weights of the experts (MELA / MoE policies only)"),
}
"""Every per-step array of a trace: shape and meaning (the HDF5 layout uses the same names)."""


@dataclass
class Trace:
    """One episode's per-step arrays (``TRACE_FIELDS``) and the constants the metrics need."""

    data: dict[str, np.ndarray]
    dt: float = 0.04  # policy period (s)
    target_height: float = 0.48  # m
    reference_speed: float = 0.3  # m/s
    gait_period: float = 0.6  # s
    torque_limit: np.ndarray = field(default_factory=lambda: np.full(12, np.inf))
    reward_terms: dict[str, np.ndarray] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)  # init_pose, start_upright, seed, ...

    def __getitem__(self, key: str) -> np.ndarray:
        return self.data[key]

    def __len__(self) -> int:
        return len(self.data["time"])

    @property
    def started_fallen(self) -> bool:
        """True if the episode started not upright (``info["start_upright"]``, set by the runner
        from the state after reset)."""
        return not bool(self.info.get("start_upright", True))


# --- per-row masks ----------------------------------------------------------------------------
def is_upright(tilt: Any, height: Any, target_height: float) -> Any:
    """The upright rule on scalars or arrays: tilt (rad) < 30 deg and height (m) >= 80 % of the
    target height. The one definition every success rule and the trainer's evaluation use."""
    return (np.asarray(tilt) < math.radians(UPRIGHT_TILT_DEG)) & (
        np.asarray(height) >= UPRIGHT_HEIGHT_FRAC * target_height
    )


def upright(tr: Trace) -> np.ndarray:
    """(T,) bool: :func:`is_upright` with the trunk height above the ground (``height``)."""
    return is_upright(tr["tilt"], tr["height"], tr.target_height)


def fallen(tr: Trace) -> np.ndarray:
    """(T,) bool: tilt > 60 deg or the trunk touches the world."""
    return (tr["tilt"] > math.radians(FALLEN_TILT_DEG)) | tr["trunk_contact"].astype(bool)


def fall_times(tr: Trace) -> list[float]:
    """Times (s) of the falls: rows where the robot becomes *fallen* having been *upright* since
    the start or since its last fall (hysteresis: a tilt wavering around 60 deg is one fall; a
    start in a fall pose is not a fall)."""
    f, u = fallen(tr), upright(tr)
    armed = not tr.started_fallen
    out: list[float] = []
    for ti, fi, ui in zip(tr["time"].tolist(), f.tolist(), u.tolist()):
        if fi and armed:
            out.append(float(ti))
            armed = False
        elif ui:
            armed = True
    return out


def fall_count(tr: Trace) -> int:
    """Falls (:func:`fall_times`)."""
    return len(fall_times(tr))


def fall_recoveries(tr: Trace, trots: bool = True) -> dict[str, float]:
    """How the episode's falls were recovered, each fall taken as a disturbance at its own
    time: ``fall_restore_s``, the median over the falls of the time to restore posture from
    the fall row; ``fall_resume_s``, the median time from that restore to trotting resumed
    (``trots`` only); ``fall_recover_s``, the median of their sum (fall to trotting again);
    ``falls_recovered``, the share of falls whose posture was restored (and, with ``trots``,
    trotting resumed) before the episode ended. NaN where the episode has no fall; a fall
    never recovered is left out of the medians but counts against the share."""
    nan = float("nan")
    times = fall_times(tr)
    if not times:
        return dict.fromkeys(FALL_RECOVERY_KEYS, nan)
    restores, resumes, totals = [], [], []
    ok = 0
    for t_f in times:
        r = restore_time(tr, t_f)
        if r is None:
            continue
        restores.append(r)
        if not trots:
            ok += 1
            continue
        g = resume_time(tr, t_f + r)
        if g is None:
            continue
        ok += 1
        resumes.append(g)
        totals.append(r + g)

    def med(x: list[float]) -> float:
        return float(np.median(x)) if x else nan

    return {
        "fall_restore_s": med(restores),
        "fall_resume_s": med(resumes) if trots else nan,
        "fall_recover_s": med(totals) if trots else nan,
        "falls_recovered": ok / len(times),
    }


def ends_upright(tr: Trace, last_s: float = 1.0) -> bool:
    """Upright in every row of the last ``last_s`` seconds."""
    n = max(1, int(round(last_s / tr.dt)))
    u = upright(tr)
    return bool(len(u) >= n and u[-n:].all())


def stood_beyond(tr: Trace, x_m: float, feet: tuple[int, ...]) -> float:
    """Seconds until every foot of ``feet`` (indices, order FL FR HL HR) has touched the world
    with its centre beyond ``x = x_m``: on a slope or plank whose edge lies across the path
    at ``x_m`` (a foot stubbing the edge's face has its centre before it), the time that pair
    of feet is up. NaN if one of them never is, or the trace has no foot positions (traces
    written before they were recorded)."""
    if not len(tr) or "foot_pos" not in tr.data:
        return float("nan")
    on = tr["foot_contact"][:, list(feet)] & (tr["foot_pos"][:, list(feet), 0] > x_m)
    if not on.any(axis=0).all():
        return float("nan")
    return float(tr["time"][on.argmax(axis=0).max()])


def edge_figures(tr: Trace, x_m: float) -> dict[str, float]:
    """The hold-up at an edge across the path at ``x = x_m`` (the hillside's foot, the seesaw's
    low end): ``front_on_s`` and ``hind_on_s``, the times both front and both hind feet are up
    (:func:`stood_beyond`), and ``edge_hold_s``, the time between (NaN where either is)."""
    front, hind = stood_beyond(tr, x_m, (0, 1)), stood_beyond(tr, x_m, (2, 3))
    return {"front_on_s": front, "hind_on_s": hind, "edge_hold_s": hind - front}


# --- disturbance response ---------------------------------------------------------------------
def restore_time(tr: Trace, t_d: float) -> float | None:
    """Seconds from the disturbance at ``t_d`` until posture is restored (module docstring)."""
    t = tr["time"]
    rows = np.flatnonzero(t >= t_d - 1e-9)
    if len(rows) == 0:
        return None
    u = upright(tr)
    lost = rows[~u[rows]]
    if len(lost) == 0:
        return 0.0
    hold = max(1, int(round(RESTORE_HOLD_S / tr.dt)))
    for i in range(int(lost[0]), len(u) - hold + 1):
        if u[i : i + hold].all():
            return round(float(t[i] - t_d), 9)
    return None


def _dominant_pairs(contact: np.ndarray) -> np.ndarray:
    """(T,) int: +1 where pair (FL, HR) dominates, -1 where (FR, HL) does, 0 otherwise."""
    c = contact.astype(bool)
    a = c[:, 0] & c[:, 3] & (c[:, 1].astype(int) + c[:, 2] <= 1)
    b = c[:, 1] & c[:, 2] & (c[:, 0].astype(int) + c[:, 3] <= 1)
    return a.astype(int) - b.astype(int)


def trot_pattern_time(tr: Trace, t_from: float) -> float | None:
    """Time (s, absolute) at which a diagonal-pair alternation completes, from ``t_from`` on."""
    t = tr["time"]
    dom = _dominant_pairs(tr["foot_contact"])
    first = 0
    for i in np.flatnonzero(t >= t_from - 1e-9):
        if dom[i] == 0:
            continue
        if first == 0:
            first = int(dom[i])
        elif dom[i] == -first:
            return float(t[i])
    return None


def speed_recovered_time(tr: Trace, t_from: float) -> float | None:
    """Time (s, absolute) at which the trailing one-period mean forward speed, over rows at or
    after ``t_from``, first reaches 50 % of the reference speed; None if the reference is 0."""
    if tr.reference_speed <= 0:
        return None
    t = tr["time"]
    n = max(1, int(round(tr.gait_period / tr.dt)))
    rows = np.flatnonzero(t >= t_from - 1e-9)
    if len(rows) < n:
        return None
    v = tr["forward_speed"][rows]
    means = np.convolve(v, np.ones(n) / n, mode="valid")  # mean of v[j : j + n]
    ok = np.flatnonzero(means >= RESUME_SPEED_FRAC * tr.reference_speed)
    if len(ok) == 0:
        return None
    return float(t[rows[ok[0] + n - 1]])


def resume_time(tr: Trace, t_restored: float) -> float | None:
    """Seconds from the restore instant ``t_restored`` until trotting resumes (docstring)."""
    cands = [x for x in (trot_pattern_time(tr, t_restored), speed_recovered_time(tr, t_restored))]
    found = [x for x in cands if x is not None]
    if not found:
        return None
    return round(float(min(found) - t_restored), 9)


# --- summaries --------------------------------------------------------------------------------
def torque_saturation(tr: Trace) -> float:
    """Share of (joint, step) samples with |tau| >= 0.99 of the joint's torque limit."""
    tau = np.abs(tr["torque"])
    if tau.size == 0:
        return float("nan")
    return float(np.mean(tau >= SATURATION_FRAC * np.asarray(tr.torque_limit)))


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def heading_error(tr: Trace) -> np.ndarray:
    """(T,) |yaw - direction to the goal| (rad); NaN where the goal is within 0.3 m."""
    delta = tr["goal"] - tr["base_pos"][:, :2]
    dist = np.linalg.norm(delta, axis=1)
    err = np.abs(wrap_angle(tr["rpy"][:, 2] - np.arctan2(delta[:, 1], delta[:, 0])))
    return np.where(dist > HEADING_MIN_DIST_M, err, np.nan)


def distance_error(tr: Trace) -> np.ndarray:
    """(T,) horizontal distance from the trunk to the goal (m)."""
    return np.linalg.norm(tr["goal"] - tr["base_pos"][:, :2], axis=1)


def lateral_tracking(
    t: np.ndarray, y: np.ndarray, y_target: np.ndarray, max_lag_s: float = 6.0
) -> tuple[float, float]:
    """How the robot's sideways position follows the target's: (gain, lag_s).

    ``gain`` = std(y) / std(y_target) (1: the full amplitude; NaN if the target does not move
    sideways); ``lag_s`` = the delay (s, 0..``max_lag_s``) that best aligns y with y_target
    (largest correlation between y_target and y that many seconds later); NaN with under two
    rows.
    """
    if len(t) < 2 or float(np.std(y_target)) < 1e-9:
        return float("nan"), float("nan")
    dt = float(np.median(np.diff(t)))
    lags = np.arange(0, min(int(round(max_lag_s / dt)), len(t) - 2) + 1)
    cc = [_correlation(y_target[: len(t) - k], y[k:]) for k in lags]
    return float(np.std(y) / np.std(y_target)), float(lags[int(np.nanargmax(cc))] * dt)


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation of two equal-length signals; -inf where either is constant."""
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    return float(np.dot(a, b)) / den if den > 1e-12 else -math.inf


def _nanmean(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return float(x.mean()) if x.size else float("nan")


def peak_roll_pitch(tr: Trace) -> tuple[float, float]:
    """Peak |roll| and |pitch| (deg); from the first upright row on for fall-pose starts."""
    rpy = tr["rpy"]
    start = 0
    if tr.started_fallen:
        u = np.flatnonzero(upright(tr))
        if len(u) == 0:
            return float("nan"), float("nan")
        start = int(u[0])
    r = np.abs(rpy[start:, 0])
    p = np.abs(rpy[start:, 1])
    if r.size == 0:
        return float("nan"), float("nan")
    return float(np.degrees(r.max())), float(np.degrees(p.max()))


def episode_metrics(
    tr: Trace, t_disturb: float | None, tracks_target: bool, trots: bool = True
) -> dict[str, float | int | bool | None]:
    """The table's figures for one episode (NaN / None where they do not apply: no disturbance
    -> no restore/resume times; ``trots`` False (fall recovery) -> no resume time)."""
    restore = resume = None
    if t_disturb is not None and len(tr):
        restore = restore_time(tr, t_disturb)
        if restore is not None and trots:
            resume = resume_time(tr, t_disturb + restore)
    roll, pitch = peak_roll_pitch(tr) if len(tr) else (float("nan"), float("nan"))
    nan = float("nan")
    rec = fall_recoveries(tr, trots) if len(tr) else dict.fromkeys(FALL_RECOVERY_KEYS, nan)
    return {
        "falls": fall_count(tr) if len(tr) else 0,
        "disturbance_s": t_disturb,
        "restore_s": restore,
        "resume_s": resume,
        "forward_speed_m_s": _nanmean(tr["forward_speed"]),
        "yaw_rate_rad_s": _nanmean(np.abs(tr["yaw_rate"])),
        "heading_error_deg": (
            float(np.degrees(_nanmean(heading_error(tr)))) if tracks_target else float("nan")
        ),
        "distance_error_m": _nanmean(distance_error(tr)) if tracks_target else float("nan"),
        "peak_roll_deg": roll,
        "peak_pitch_deg": pitch,
        "torque_saturation": torque_saturation(tr),
        "return": float(np.sum(tr["reward"])) if len(tr) else 0.0,
        "ends_upright": ends_upright(tr) if len(tr) else False,
        **rec,
    }


FALL_RECOVERY_KEYS = ("fall_restore_s", "fall_resume_s", "fall_recover_s", "falls_recovered")
"""The per-episode fall figures of :func:`fall_recoveries`, in every episode's metrics."""


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate ``successes / n``; (0, 1) when n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return max(0.0, centre - half), min(1.0, centre + half)
