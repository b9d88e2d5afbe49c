"""Terrain scenarios (fig. S14): gravel, inclined slabs, a seesaw and rough planks; and a
static hillside, the seesaw's climb without its tipping."""

from __future__ import annotations

import math
from typing import Annotated

import mujoco
import numpy as np
from pydantic import Field, model_validator

from melacli.env.poses import rpy_to_quat
from melacli.env.terrain import slope_pose
from melacli.eval import metrics as em
from melacli.eval.scenarios.base import LOOSE, WORLD, LocomotionParams, ScenarioParams
from melacli.eval.scenarios.locomotion import LocomotionScenario


# --- terrain (fig. S14) -------------------------------------------------------------------------
class FieldParams(LocomotionParams):
    """Objects spread over a field ahead of the robot."""

    episode_s: float = Field(15.0, gt=0, le=120, description="episode length (s)")
    field_start_m: float = Field(0.6, ge=0.3, le=10, description="field starts at x (m)")
    field_length_m: float = Field(4.0, gt=0, le=20, description="field length along x (m)")
    field_width_m: float = Field(1.6, gt=0, le=10, description="field width along y (m)")


def _field_xy(
    p: FieldParams, rng: np.random.Generator, n: int, reach: np.ndarray | float = 0.0
) -> np.ndarray:
    """(n, 2) object centres in the field; an object reaching ``reach`` m (along x) from its
    centre is pushed ahead so that none starts under the robot (x >= field_start_m)."""
    x = p.field_start_m + rng.uniform(0, p.field_length_m, n)
    y = rng.uniform(-p.field_width_m / 2, p.field_width_m / 2, n)
    x = np.maximum(x, p.field_start_m + np.asarray(reach))
    return np.stack([x, y], axis=1)


Length = Annotated[float, Field(gt=0, le=5)]
"""A size in metres: above 0, at most 5 m."""
Height = Annotated[float, Field(ge=-1, le=2)]
"""A height in metres, -1 to 2 m."""


def _quat(roll: float, pitch: float, yaw: float) -> list[float]:
    return rpy_to_quat(roll, pitch, yaw).tolist()


class GravelParams(FieldParams):
    n_stones: int = Field(120, ge=0, le=2000, description="number of free cubes")
    sizes_m: list[Length] = Field(
        [0.02, 0.035, 0.05], min_length=1, description="cube edge lengths drawn from (m)"
    )
    density: float = Field(2500.0, gt=0, description="stone density (kg/m^3)")


class Gravel(LocomotionScenario):
    """Free cubes of 0.02, 0.035 and 0.05 m (fig. S14A)."""

    Params = GravelParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, GravelParams)
        spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        xy = _field_xy(p, rng, p.n_stones, reach=0.05)
        sizes = rng.choice(np.asarray(p.sizes_m), p.n_stones)
        yaws = rng.uniform(-np.pi, np.pi, p.n_stones)
        for i in range(p.n_stones):
            h = float(sizes[i]) / 2
            b = spec.worldbody.add_body(
                name=f"stone{i}", pos=[*xy[i], h], quat=_quat(0, 0, float(yaws[i]))
            )
            b.sleep = mujoco.mjtSleepPolicy.mjSLEEP_INIT
            b.add_freejoint()
            b.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[h, h, h],
                density=p.density,
                rgba=[0.5, 0.45, 0.4, 1],
                **LOOSE,
            )


class SlabParams(FieldParams):
    n_slabs: int = Field(16, ge=0, le=500, description="number of slabs")
    max_tilt_deg: float = Field(25.0, ge=0, le=60, description="max roll/pitch of a slab (deg)")
    top_m: tuple[Height, Height] = Field((0.05, 0.15), description="range of slab top heights (m)")

    @model_validator(mode="after")
    def _ordered(self) -> SlabParams:
        if self.top_m[0] > self.top_m[1]:
            raise ValueError(f"top_m: {list(self.top_m)} must be [low, high] with low <= high")
        return self


class InclinedSlabs(LocomotionScenario):
    """Static 0.4 x 0.4 x 0.2 m slabs at random orientations, partly sunk (fig. S14B)."""

    Params = SlabParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, SlabParams)
        half = np.array([0.2, 0.2, 0.1])
        xy = _field_xy(p, rng, p.n_slabs, reach=0.3)
        lim = math.radians(p.max_tilt_deg)
        for i in range(p.n_slabs):
            r, pt, y = rng.uniform(-lim, lim), rng.uniform(-lim, lim), rng.uniform(-np.pi, np.pi)
            q = rpy_to_quat(r, pt, y)
            mat = np.empty(9)
            mujoco.mju_quat2Mat(mat, q)
            reach = float(np.abs(mat.reshape(3, 3)[2]) @ half)  # highest point above centre
            top = rng.uniform(*p.top_m)
            spec.worldbody.add_geom(
                name=f"slab{i}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=half.tolist(),
                pos=[*xy[i], top - reach],
                quat=q.tolist(),
                rgba=[0.6, 0.6, 0.55, 1],
                **WORLD,
            )


class SeesawParams(LocomotionParams):
    episode_s: float = Field(15.0, gt=0, le=120, description="episode length (s)")
    max_deg: float = Field(10.0, gt=0, le=30, description="max inclination of the seesaw (deg)")
    start_m: float = Field(0.6, ge=0.45, le=10, description="low end of the plank at x (m)")
    length_m: float = Field(3.0, gt=0.5, le=10, description="plank length (m)")
    width_m: float = Field(1.0, gt=0.3, le=5, description="plank width (m)")
    mass_kg: float = Field(30.0, gt=0, le=500, description="plank mass (kg)")


class Seesaw(LocomotionScenario):
    """A plank on a hinge tipping between -max_deg and +max_deg (fig. S14C)."""

    Params = SeesawParams
    THICK = 0.05

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, SeesawParams)
        th = math.radians(p.max_deg)
        half_l = p.length_m / 2
        x_pivot = p.start_m + half_l * math.cos(th)
        z_pivot = half_l * math.sin(th) + self.THICK / 2 * math.cos(th)
        b = spec.worldbody.add_body(name="seesaw", pos=[x_pivot, 0, z_pivot], quat=_quat(0, -th, 0))
        # qpos0 = ref = -th is the body's pose as written: low end (-x) on the floor
        b.add_joint(
            name="seesaw_hinge",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0, 1, 0],
            ref=-th,
            range=[-th, th],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            damping=5.0,
        )
        b.add_geom(
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[half_l, p.width_m / 2, self.THICK / 2],
            mass=p.mass_kg,
            rgba=[0.55, 0.4, 0.25, 1],
            **WORLD,
        )
        spec.worldbody.add_geom(  # the fulcrum, visual only
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.05, p.width_m / 2, z_pivot / 2],
            pos=[x_pivot, 0, z_pivot / 2],
            contype=0,
            conaffinity=0,
            rgba=[0.3, 0.3, 0.3, 1],
        )

    def pivot_x(self, p: SeesawParams) -> float:
        return p.start_m + p.length_m / 2 * math.cos(math.radians(p.max_deg))

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        return (
            super().extra_metrics(tr, p)
            | {"max_x_m": float(tr["base_pos"][:, 0].max()) if len(tr) else float("nan")}
            | em.edge_figures(tr, p.start_m)
        )

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The trotting rule (no fall, ends upright, mean forward speed >= min_speed_frac of the
        reference) and the trunk passes beyond the pivot, so the seesaw has tipped under it."""
        assert isinstance(p, SeesawParams)
        crossed = len(tr) > 0 and float(tr["base_pos"][:, 0].max()) > self.pivot_x(p)
        return crossed and LocomotionScenario.success(self, tr, p)


class HillsideParams(LocomotionParams):
    episode_s: float = Field(15.0, gt=0, le=120, description="episode length (s)")
    slope_deg: float = Field(10.0, ge=0, le=30, description="inclination (deg): the seesaw's")
    edge_m: float = Field(
        0.049, ge=0, le=0.3, description="height of the slope's low edge (m): the seesaw's plank"
    )
    start_m: float = Field(0.6, ge=0.45, le=10, description="the slope's foot at x (m)")
    length_m: float = Field(6.0, gt=0.5, le=20, description="slope length (m)")
    width_m: float = Field(3.0, gt=0.3, le=10, description="slope width (m)")
    climb_m: float = Field(
        1.5, gt=0, le=20, description="success: the trunk gets this far up past the foot (m)"
    )


class Hillside(LocomotionScenario):
    """A static slope rising from x = start_m, its low edge edge_m high: the seesaw's plank
    (10 deg, 4.9 cm) as a long fixed ramp, so a failure is the climb or the edge, not the
    tipping."""

    Params = HillsideParams
    THICK = 0.2

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, HillsideParams)
        th = math.radians(p.slope_deg)
        centre, quat = slope_pose(p.start_m, p.edge_m, th, 0.0, p.length_m, self.THICK)
        spec.worldbody.add_geom(
            name="hillside",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[p.length_m / 2, p.width_m / 2, self.THICK / 2],
            pos=centre.tolist(),
            quat=quat.tolist(),
            rgba=[0.55, 0.5, 0.4, 1],
            **WORLD,
        )

    def extra_metrics(self, tr, p):  # type: ignore[no-untyped-def]
        assert isinstance(p, HillsideParams)
        climb = float(tr["base_pos"][:, 0].max()) - p.start_m if len(tr) else float("nan")
        return super().extra_metrics(tr, p) | {"climb_m": climb} | em.edge_figures(tr, p.start_m)

    def success(self, tr: em.Trace, p: ScenarioParams) -> bool:
        """The trotting rule (no fall, ends upright, mean forward speed >= min_speed_frac of
        the reference) and the trunk gets climb_m up the slope past its foot."""
        assert isinstance(p, HillsideParams)
        climbed = len(tr) > 0 and float(tr["base_pos"][:, 0].max()) - p.start_m >= p.climb_m
        return climbed and LocomotionScenario.success(self, tr, p)


class PlankParams(FieldParams):
    n_planks: int = Field(16, ge=0, le=500, description="number of free planks")
    mass_kg: float = Field(2.5, gt=0, le=100, description="plank mass (kg)")
    size_m: tuple[Length, Length, Length] = Field((1.2, 0.12, 0.02), description="plank size (m)")


class RoughPlanks(LocomotionScenario):
    """Free 2.5 kg planks of 1.2 x 0.12 x 0.02 m lying at random (fig. S14D); planks do not
    collide with each other (each lies on the floor), so crossings overlap."""

    Params = PlankParams

    def edit_spec(self, spec, p, rng):  # type: ignore[no-untyped-def]
        assert isinstance(p, PlankParams)
        spec.option.enableflags |= int(mujoco.mjtEnableBit.mjENBL_SLEEP)
        half = [s / 2 for s in p.size_m]
        yaws = rng.uniform(-np.pi, np.pi, p.n_planks)
        reach = np.abs(np.cos(yaws)) * half[0] + np.abs(np.sin(yaws)) * half[1]
        xy = _field_xy(p, rng, p.n_planks, reach)
        for i in range(p.n_planks):
            b = spec.worldbody.add_body(
                name=f"plank{i}", pos=[*xy[i], half[2]], quat=_quat(0, 0, float(yaws[i]))
            )
            b.sleep = mujoco.mjtSleepPolicy.mjSLEEP_INIT
            b.add_freejoint()
            b.add_geom(
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=half,
                mass=p.mass_kg,
                rgba=[0.7, 0.55, 0.35, 1],
                **LOOSE,
            )
