"""Trotting and target scenarios: flat ground, the disturbance base, steering on the spot,
target following and variable speed (fig. S4A, S5, note S3)."""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

from melacli.env import steering
from melacli.eval import metrics as em
from melacli.eval.gait import gait_metrics, heading_drift_deg
from melacli.eval.scenarios.base import (
    DisturbanceParams,
    LocomotionParams,
    Scenario,
    ScenarioParams,
)

GAIT_SKIP_S = 1.0
"""Gait figures skip the first second (the start transient)."""


# ------------------------------------------------------------------------- trotting scenarios
class LocomotionScenario(Scenario):
    """Trotting forward on some ground, with a carrot goal ahead."""

    Params = LocomotionParams
    task = "trotting"

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        x = 0.0 if env is None else float(env.physics.base_pos()[0])
        return np.array([x + p.lead_m, 0.0])

    def extra_metrics(self, tr: em.Trace, p: ScenarioParams) -> dict[str, float]:
        """The gait figures of :mod:`melacli.eval.gait` (contact-phase correlations, stride
        period, cadence, touchdowns per stride, duty factor, swing apex) from the first second
        on, and the heading drift over the episode (signed, and its size)."""
        rows = tr["time"] >= GAIT_SKIP_S
        feet = tr["foot_height"][rows] if "foot_height" in tr.data else None
        out = gait_metrics(tr["foot_contact"][rows], tr["rpy"][rows, 2], tr.dt, feet)
        out["heading_drift_deg"] = heading_drift_deg(tr["rpy"][:, 2])
        out["heading_drift_abs_deg"] = abs(out["heading_drift_deg"])
        return out

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """No fall (unless allow_falls) and ends upright (last second), and the mean forward
        speed is at least min_speed_frac (0.5) of the reference speed (0.3 m/s); a start in a
        fall pose must first restore posture within max_restore_s, and the speed is then
        averaged from the restore instant on."""
        assert isinstance(p, LocomotionParams)
        t0 = 0.0
        if tr.started_fallen:
            r = em.restore_time(tr, 0.0)
            if r is None or r > p.max_restore_s:
                return False
            t0 = r
        if not p.allow_falls and em.fall_count(tr) > 0:
            return False
        if not em.ends_upright(tr):
            return False
        v = tr["forward_speed"][tr["time"] >= t0]
        return bool(len(v) and v.mean() >= p.min_speed_frac * tr.reference_speed)


class DisturbanceScenario(LocomotionScenario):
    """Trotting with a disturbance at ``at_s``."""

    Params = DisturbanceParams

    def disturbance_time(self, tr: em.Trace, p: ScenarioParams) -> float | None:
        assert isinstance(p, DisturbanceParams)
        return p.at_s

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """After the disturbance, posture is restored within max_restore_s (3 s) and trotting
        resumes within max_resume_s (3 s) of that (see melacli.eval.metrics), and the robot ends
        upright (last second); a fall in between is allowed if recovered."""
        assert isinstance(p, LocomotionParams)
        t_d = self.disturbance_time(tr, p)
        if t_d is None:
            return False
        r = em.restore_time(tr, t_d)
        if r is None or r > p.max_restore_s:
            return False
        s = em.resume_time(tr, t_d + r)
        return s is not None and s <= p.max_resume_s and em.ends_upright(tr)


class SteeringParams(ScenarioParams):
    episode_s: float = Field(12.0, gt=0, le=120, description="episode length (s)")
    pose: str = Field("stand", description="initial pose: gait or a fall pose of fig. S26")
    radius_m: float = Field(0.25, gt=0, le=3, description="target distance (m)")
    angle_deg: float = Field(90.0, gt=0, lt=180, description="target bearing change (deg)")
    switch_s: float = Field(6.0, gt=0, description="target moves to the other side at (s)")
    max_heading_error_deg: float = Field(30.0, gt=0, le=180, description="success threshold")
    max_drift_m: float = Field(0.75, gt=0, description="max trunk displacement (m)")
    first: Literal["left", "right"] = Field(
        "left",
        description="the first phase's turn (the paper: left); right measures each turn from "
        "the other start (standing still, or turning the other way)",
    )

    def phases(self) -> tuple[tuple[str, float, float, float], tuple[str, float, float, float]]:
        """The two phases as (name, start s, end s, sign: +1 left, -1 right), in time order."""
        a, b = ("left", "right") if self.first == "left" else ("right", "left")
        sign = {"left": 1.0, "right": -1.0}
        return (a, 0.0, self.switch_s, sign[a]), (b, self.switch_s, self.episode_s, sign[b])


PHASE_END_S = 0.5
"""A steering phase's end figures are means over its last this many seconds."""


def _phase_rows(t: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    """(the steps of the phase (lo, hi] (s), those of its last :data:`PHASE_END_S`) of the
    times ``t`` (T,), as bool masks (T,)."""
    rows = (t > lo + 1e-9) & (t <= hi + 1e-9)
    return rows, rows & (t > hi - PHASE_END_S)


TURN_REACH = 0.9
"""Share of the commanded heading change that ends a turn for the turning rate."""


def _turn_rate(t: np.ndarray, yaw: np.ndarray, t0: float, rows: np.ndarray, change: float) -> float:
    """Mean yaw rate (rad/s) of a turn by ``change`` (rad, signed) that starts at ``t0``: the
    heading change up to the first step of ``rows`` where it reaches ``TURN_REACH * change``,
    over the time taken; NaN if it never does. ``yaw`` is unwrapped (rad), one per step."""
    idx = np.flatnonzero(rows)
    if not len(idx):
        return float("nan")
    start = idx[0] - 1 if idx[0] > 0 else idx[0]
    turned = (yaw[idx] - yaw[start]) * math.copysign(1.0, change)
    hit = np.flatnonzero(turned >= TURN_REACH * abs(change))
    if not len(hit):
        return float("nan")
    k = idx[hit[0]]
    return float((yaw[k] - yaw[start]) / (t[k] - (t[start] if start != idx[0] else t0)))


class SteeringOnSpot(Scenario):
    """A target ``radius_m`` away at ``angle_deg`` to the left; at ``switch_s`` it jumps to
    ``angle_deg`` to the right of the heading the robot then has (fig. S4A, S6). With
    ``first=right`` the same, mirrored: right first, then left."""

    Params = SteeringParams
    task = "target-following"
    tracks_target = True

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, SteeringParams)
        (_, _, _, s1), (_, _, _, s2) = p.phases()
        a = math.radians(p.angle_deg)
        if env is None or t < p.switch_s - 1e-9:
            return p.radius_m * np.array([math.cos(s1 * a), math.sin(s1 * a)])
        if "second_goal" not in state:
            h = env.physics.yaw() + s2 * a
            base = env.physics.base_pos()[:2]
            state["second_goal"] = base + p.radius_m * np.array([math.cos(h), math.sin(h)])
        return state["second_goal"]

    def _phase_figures(self, tr: em.Trace, p: SteeringParams) -> dict[str, float]:
        """Per phase (left, right, in either order): the mean and peak yaw rate over the
        phase, the turning rate (the heading change until it first reaches ``TURN_REACH`` of
        ``angle_deg``, divided by the time it took: the "average turning velocity" of the
        paper's fig. S6; NaN when the turn never got that far), the heading error at the end;
        and the drift."""
        t, yaw_rate = tr["time"], tr["yaw_rate"]
        yaw = np.unwrap(tr["rpy"][:, 2]) if len(tr) else np.zeros(0)
        out: dict[str, float] = {}
        for name, lo, hi, sign in p.phases():
            rows, end = _phase_rows(t, lo, hi)
            out[f"yaw_rate_{name}_rad_s"] = float(yaw_rate[rows].mean()) if rows.any() else 0.0
            out[f"turn_rate_{name}_rad_s"] = _turn_rate(
                t, yaw, lo, rows, sign * math.radians(p.angle_deg)
            )
            peak = yaw_rate[rows]
            out[f"peak_yaw_rate_{name}_rad_s"] = (
                float(peak[np.argmax(np.abs(peak))]) if rows.any() else 0.0
            )
            if lo == 0.0:
                target = sign * math.radians(p.angle_deg)
            else:
                sw = np.flatnonzero(t >= p.switch_s - 1e-9)
                yaw_sw = tr["rpy"][sw[0] - 1, 2] if len(sw) and sw[0] > 0 else 0.0
                target = yaw_sw + sign * math.radians(p.angle_deg)
            err = np.abs(em.wrap_angle(tr["rpy"][end, 2] - target))
            out[f"heading_error_{name}_end_deg"] = (
                float(np.degrees(err.mean())) if end.any() else float("nan")
            )
        out["drift_m"] = (
            float(np.linalg.norm(tr["base_pos"][:, :2], axis=1).max()) if len(tr) else 0.0
        )
        return out

    def _bearing_figures(self, tr: em.Trace, p: SteeringParams) -> dict[str, float]:
        """Per phase: the mean |heading - the target's bearing from the trunk| (deg) over its
        last 0.5 s. Beside the scored ``heading_error_*`` (against the bearing the target had
        from the start), it tells a turn that faces the target from one whose trunk walked
        until the target's bearing moved: with the target 0.25 m away, 0.1 m of drift sideways
        moves its bearing by about 20 deg."""
        out: dict[str, float] = {}
        for name, lo, hi, _sign in p.phases():
            _, end = _phase_rows(tr["time"], lo, hi)
            if not end.any():
                out[f"bearing_error_{name}_end_deg"] = float("nan")
                continue
            err, _ = steering.bearing_error(
                tr["rpy"][end, 2], tr["base_pos"][end, :2], tr["goal"][end, :2]
            )
            out[f"bearing_error_{name}_end_deg"] = float(np.degrees(np.abs(err).mean()))
        return out

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, SteeringParams)
        return {**self._phase_figures(tr, p), **self._bearing_figures(tr, p)}

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """At the end of each phase (mean over its last 0.5 s) the heading is within
        max_heading_error_deg (30 deg) of the target bearing (the first turn from the start,
        the second from the heading at the switch), no fall, and the trunk stays within
        max_drift_m (0.75 m) of its start."""
        assert isinstance(p, SteeringParams)
        f = self._phase_figures(tr, p)
        lim = p.max_heading_error_deg
        return bool(
            f["heading_error_left_end_deg"] < lim
            and f["heading_error_right_end_deg"] < lim
            and em.fall_count(tr) == 0
            and f["drift_m"] <= p.max_drift_m
        )


class SteeringCommand(SteeringOnSpot):
    """The real robot's steering test (Fig. 5B, fig. S6-S7): the target is a position relative
    to the robot (a user command), held ``radius_m`` away at ``angle_deg`` to the left of its
    heading and, from ``switch_s``, to the right, so it never comes closer or lines up and the
    robot turns on the spot for the whole phase. The mean yaw rate of a phase is the paper's
    "average turning velocity" (1.6 rad/s left, -1.1 right on the real robot). ``first=right``
    mirrors it: right, then left."""

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, SteeringParams)
        (_, _, _, s1), (_, _, _, s2) = p.phases()
        side = math.radians(p.angle_deg) * (s1 if t < p.switch_s - 1e-9 else s2)
        if env is None:
            return p.radius_m * np.array([math.cos(side), math.sin(side)])
        h = env.physics.yaw() + side
        return env.physics.base_pos()[:2] + p.radius_m * np.array([math.cos(h), math.sin(h)])

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, SteeringParams)
        return self._phase_figures(tr, p)  # the target never lines up: no bearing figures

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """Each phase turns the heading by at least 0.9 x angle_deg (90 deg) its way (the
        first from the start, the second from the heading at the switch), no fall, and the
        trunk stays within max_drift_m (0.75 m) of its start."""
        assert isinstance(p, SteeringParams)
        f = self._phase_figures(tr, p)
        return bool(
            math.isfinite(f["turn_rate_left_rad_s"])
            and math.isfinite(f["turn_rate_right_rad_s"])
            and em.fall_count(tr) == 0
            and f["drift_m"] <= p.max_drift_m
        )


class TargetParams(ScenarioParams):
    episode_s: float = Field(40.0, gt=0, le=120, description="episode length (s)")
    pose: str = Field("prone", description="initial pose: gait or a fall pose of fig. S26")
    lead_m: float = Field(0.5, ge=0, le=6, description="target starts this far ahead (m)")
    speed_m_s: float = Field(0.25, ge=0, le=2, description="target speed along x (m/s)")
    straight_s: float = Field(7.0, ge=0, description="straight motion until (s)")
    amplitude_m: float = Field(1.0, ge=0, le=5, description="lateral sine amplitude (m)")
    period_s: float = Field(12.0, gt=0, le=100, description="lateral sine period (s)")
    settle_s: float = Field(10.0, ge=0, description="errors judged from this time on (s)")
    max_error_m: float = Field(1.0, gt=0, description="success: mean distance error below (m)")


class TargetFollowing(Scenario):
    """Note S3: the target moves straight along +x at constant speed for ``straight_s`` (7 s),
    then a lateral sine is superimposed until the end (40 s); the robot starts prone."""

    Params = TargetParams
    task = "target-following"
    tracks_target = True

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, TargetParams)
        y = 0.0
        if t > p.straight_s:
            y = p.amplitude_m * math.sin(2 * math.pi * (t - p.straight_s) / p.period_s)
        return np.array([p.lead_m + p.speed_m_s * t, y])

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        """The settled distance error (the success figure) and how it splits (note S3, fig.
        S22C), from ``settle_s`` on unless said: ``along_track_lag_m`` (mean target x - robot
        x), ``lateral_error_m`` (mean |target y - robot y|), ``lateral_gain`` and
        ``lateral_lag_s`` (:func:`melacli.eval.metrics.lateral_tracking`), ``yaw_offset_deg``
        (mean signed yaw from ``settle_s`` on: 0 for a follower that turns left and right
        alike, the MoE's "offset body yaw" otherwise) and ``yaw_offset_straight_deg`` (the
        same over the straight part once upright, 2 s to ``straight_s``)."""
        assert isinstance(p, TargetParams)
        nan = float("nan")
        t = tr["time"]
        rows = t >= p.settle_s
        err = em.distance_error(tr)[rows]
        out = {"settled_distance_error_m": float(err.mean()) if len(err) else nan}
        pos, goal, yaw = tr["base_pos"][rows], tr["goal"][rows], tr["rpy"][rows, 2]
        gain, lag = em.lateral_tracking(t[rows], pos[:, 1], goal[:, 1])
        straight = (t >= 2.0) & (t <= p.straight_s)
        any_rows = bool(rows.any())
        out |= {
            "along_track_lag_m": float(np.mean(goal[:, 0] - pos[:, 0])) if any_rows else nan,
            "lateral_error_m": float(np.mean(np.abs(goal[:, 1] - pos[:, 1]))) if any_rows else nan,
            "lateral_gain": gain,
            "lateral_lag_s": lag,
            "yaw_offset_deg": float(np.degrees(np.mean(yaw))) if any_rows else nan,
            "yaw_offset_straight_deg": (
                float(np.degrees(np.mean(tr["rpy"][straight, 2]))) if straight.any() else nan
            ),
        }
        return out

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The mean distance to the target from settle_s (10 s) on is at most max_error_m
        (1 m), and the robot ends upright (last second)."""
        assert isinstance(p, TargetParams)
        e = self.extra_metrics(tr, p)["settled_distance_error_m"]
        return bool(np.isfinite(e) and e <= p.max_error_m and em.ends_upright(tr))


class GoalParams(ScenarioParams):
    episode_s: float = Field(25.0, gt=0, le=120, description="episode length (s)")
    pose: str = Field("stand", description="initial pose: gait or a fall pose of fig. S26")
    distance_m: float = Field(4.0, gt=0, le=20, description="goal distance from the start (m)")
    bearings: int = Field(
        8, ge=1, le=360, description="episode k's goal lies at bearing k x 360 / bearings deg"
    )
    reach_m: float = Field(0.5, gt=0, le=5, description="success: ends this close to the goal (m)")


class GoalReaching(Scenario):
    """A fixed goal ``distance_m`` (4 m) from the start, episode k's at bearing
    k x 360 / ``bearings`` deg from the heading (ahead, ahead-left, ..., behind), as the
    training goals of fig. S27 lie within 6 m at any bearing. ``reach_time_s`` is the first
    time the trunk comes within ``reach_m`` of it."""

    Params = GoalParams
    task = "target-following"
    tracks_target = True

    def goal_of(self, p: GoalParams, episode: int) -> np.ndarray:
        """(2,) episode ``episode``'s goal in the world (m); the robot starts at the origin."""
        a = 2 * math.pi * (episode % p.bearings) / p.bearings
        return p.distance_m * np.array([math.cos(a), math.sin(a)])

    def reset_options(self, p: ScenarioParams, episode: int) -> dict[str, Any]:
        assert isinstance(p, GoalParams)
        return {"pose": p.pose, "yaw": 0.0, "goal": self.goal_of(p, episode)}

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, GoalParams)
        err = em.distance_error(tr)
        near = np.flatnonzero(err <= p.reach_m)
        return {
            "final_distance_m": float(err[-1]) if len(err) else float("nan"),
            "reach_time_s": float(tr["time"][near[0]]) if len(near) else float("nan"),
        }

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The trunk ends within reach_m (0.5 m) of the goal and upright (last second)."""
        assert isinstance(p, GoalParams)
        d = self.extra_metrics(tr, p)["final_distance_m"]
        return bool(np.isfinite(d) and d <= p.reach_m and em.ends_upright(tr))


class VariableSpeedParams(ScenarioParams):
    episode_s: float = Field(20.0, gt=0, le=120, description="episode length (s)")
    speeds_m_s: list[float] = Field(
        [0.15, 0.3, 0.45, 0.2], min_length=1, description="target speed of each segment (m/s)"
    )
    segment_s: float = Field(5.0, gt=0, le=60, description="length of each speed segment (s)")
    lead_m: float = Field(0.5, ge=0, le=6, description="target starts this far ahead (m)")
    max_error_m: float = Field(1.0, gt=0, description="success: mean distance error below (m)")

    @field_validator("speeds_m_s")
    @classmethod
    def _speeds(cls, v: list[float]) -> list[float]:
        if any(not 0 <= s <= 2 for s in v):
            raise ValueError("every speed must lie in [0, 2] m/s")
        return v


class VariableSpeed(Scenario):
    """A target moving along +x whose speed changes every ``segment_s`` (fig. S5)."""

    Params = VariableSpeedParams
    task = "target-following"
    tracks_target = True

    def target_x(self, t: float, p: VariableSpeedParams) -> float:
        x, left = p.lead_m, t
        for s in p.speeds_m_s:
            dt = min(left, p.segment_s)
            x += s * dt
            left -= dt
            if left <= 0:
                return x
        return x + p.speeds_m_s[-1] * left

    def goal_at(self, env, t, p, state):  # type: ignore[no-untyped-def]
        assert isinstance(p, VariableSpeedParams)
        return np.array([self.target_x(t, p), 0.0])

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, VariableSpeedParams)
        out: dict[str, float] = {}
        t, v = tr["time"], tr["forward_speed"]
        for i, _ in enumerate(p.speeds_m_s):
            lo, hi = i * p.segment_s + 1.0, (i + 1) * p.segment_s  # 1 s to adapt
            rows = (t > lo) & (t <= hi)
            out[f"speed_segment{i}_m_s"] = float(v[rows].mean()) if rows.any() else float("nan")
        err = em.distance_error(tr)[t >= p.segment_s]
        out["settled_distance_error_m"] = float(err.mean()) if len(err) else float("nan")
        return out

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The mean distance to the target after the first segment is at most max_error_m
        (1 m), no fall, and the robot ends upright (last second)."""
        assert isinstance(p, VariableSpeedParams)
        e = self.extra_metrics(tr, p)["settled_distance_error_m"]
        return bool(
            np.isfinite(e) and e <= p.max_error_m and em.fall_count(tr) == 0 and em.ends_upright(tr)
        )
