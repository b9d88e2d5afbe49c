"""Fall recovery from the nine poses of fig. S26."""

from __future__ import annotations

from pydantic import Field, field_validator

from melacli.env.poses import FALL_POSES, POSES
from melacli.eval import metrics as em
from melacli.eval.scenarios.base import Scenario, ScenarioParams


class FallPosesParams(ScenarioParams):
    pose: str = Field(
        "cycle", description="fall pose of fig. S26, or cycle (episode i: the i-th of nine)"
    )
    max_restore_s: float = Field(8.0, gt=0, description="posture restored within (s)")

    @field_validator("pose")
    @classmethod
    def _known_pose(cls, v: str) -> str:
        if v != "cycle" and v not in POSES:
            raise ValueError(f"'{v}' unknown; choose cycle or one of {', '.join(POSES)}")
        return v


class FallPoses(Scenario):
    """Fall recovery from each of the nine poses of fig. S26 (episode i: pose i mod 9)."""

    Params = FallPosesParams
    task = "fall-recovery"

    def reset_options(self, p, episode):  # type: ignore[no-untyped-def]
        assert isinstance(p, FallPosesParams)
        pose = FALL_POSES[episode % len(FALL_POSES)].name if p.pose == "cycle" else p.pose
        return {"pose": pose, "yaw": 0.0}

    def disturbance_time(self, tr: em.Trace, p: ScenarioParams) -> float | None:
        return 0.0

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """Posture (tilt < 30 deg, height >= 80 % of 0.48 m) restored within max_restore_s
        (8 s) of the start, and upright for the whole last second."""
        assert isinstance(p, FallPosesParams)
        r = em.restore_time(tr, 0.0)
        return r is not None and r <= p.max_restore_s and em.ends_upright(tr)
