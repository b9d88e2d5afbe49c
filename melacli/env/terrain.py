"""Uneven ground in training (``env.terrain``): static boxes placed at random each episode.

The model is compiled once with ``n_boxes`` boxes (:func:`add_boxes`), each the one geom of its
own mocap body named ``terrain0`` ..., their sizes cycled from ``sizes_m``. Each episode
(:meth:`Terrain.reset`, from a generator seeded by the env's own, so the same seed gives the same
ground), with probability ``share`` every box is moved to a random place within ``field_m`` of
the start, turned to a random heading, tilted by up to ``max_tilt_deg`` in roll and pitch and
sunk so that its highest point is ``top_m`` above the floor: low steps, slabs and ramps poking
out of the floor, like the paper's inclined slabs and seesaw (fig. S14). A share ``ramp_share``
of the boxes (0 by default) is laid as a ramp instead, like the seesaw's plank: pitched along
its length by ``ramp_deg``, with the low edge of its top face ``ramp_edge_m`` above the floor,
so a 3 m box at 10 deg climbs 0.52 m. In the other episodes (1 - ``share``) the boxes
are parked under the floor and the episode is on flat ground. No part of a box lies within
``clear_m`` of the start (its centre is pushed out to ``clear_m`` plus its half-diagonal), so
the robot never starts on or in one.

A slope (``slope_share`` of the episodes, 0 by default, drawn apart from ``share``): one more,
large box (``slope_size_m``, its own mocap body ``terrain<n_boxes>``, in the model only when
``slope_share`` > 0) laid as a hillside. Its top face rises from a straight foot at a random
heading, ``slope_start_m`` from the start, by ``slope_deg``, the foot's edge ``slope_edge_m``
above the floor, so a goal on its side is a sustained climb and one beyond it a descent, like
the seesaw's plank but without its sides. Boxes under it are hidden; boxes beside it still poke
out of the floor.

Why mocap bodies: a box moves by its ``data.mocap_pos`` / ``mocap_quat``, with no recompilation,
and collides where it is. (Moving a world-body geom's ``model.geom_pos`` does not work: the
world body's collision tree is built at compile time, so the robot would walk through it.)
Mocap bodies never collide with the floor or each other (neither has degrees of freedom), and
``mjSTATE_INTEGRATION`` holds their poses, so a saved env state holds the ground too.

Heights in the rewards (``heights``): with "ground" (the default) the trunk's and the feet's
heights are measured from the ground under each (:func:`ground_heights`: the highest box top
on the vertical through the point, or the floor), as legged_gym measures the base height over
its terrain; with "floor" from the floor plane z = 0, so on a box a stance foot looks lifted
and the trunk high, and climbing is penalised. The paper trains on a flat floor, where the two
agree. The policy still observes no terrain map (neither does the paper's).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from melacli.env.config import TerrainConfig
from melacli.env.poses import rpy_to_quat

PREFIX = "terrain"
"""Names of the boxes (each mocap body and its geom): ``terrain0``, ``terrain1``, ..."""
PARK_Z = -5.0
"""Where unused boxes wait (m): under the floor, out of every contact."""
_CONTACT = {"contype": 2, "conaffinity": 3}  # as the floor: the robot collides, the world not


def add_boxes(spec: mujoco.MjSpec, cfg: TerrainConfig) -> None:
    """Add ``cfg.n_boxes`` boxes (and the slope's, last, when ``cfg.slope_share`` > 0), each
    the one geom of its own mocap body, parked, to ``spec``."""
    for i in range(cfg.total_boxes):
        is_slope = i == cfg.n_boxes
        sx, sy, sz = cfg.slope_size_m if is_slope else cfg.sizes_m[i % len(cfg.sizes_m)]
        body = spec.worldbody.add_body(name=f"{PREFIX}{i}", mocap=True, pos=[0.0, 0.0, PARK_Z])
        body.add_geom(
            name=f"{PREFIX}{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[sx / 2, sy / 2, sz / 2],
            rgba=[0.6, 0.6, 0.55, 1],
            condim=3,
            friction=[1.0, 0.02, 0.001],
            **_CONTACT,
        )


def ground_heights(
    centre: np.ndarray, rot: np.ndarray, half: np.ndarray, xy: np.ndarray
) -> np.ndarray:
    """Height (m) of the ground on the vertical through each point: the highest top of the
    boxes it passes through, or the floor (0) where it meets none (parked boxes lie under it).

    Each vertical line is cut against each box by the slab method in the box's frame, so a
    tilted box gives the height of its sloping face under the point.

    Args:
        centre: (E, n, 3) box centres (m); rot: (E, n, 3, 3) their rotations (box to world,
            MuJoCo's ``geom_xmat``); half: (n, 3) half sizes (m); xy: (E, m, 2) points (m);
            E envs, n boxes, m points per env.

    Returns:
        (E, m) ground heights (m), >= 0.
    """
    d = np.zeros((*xy.shape[:2], 1, 3))
    d[..., 0, :2] = xy
    d = d - centre[:, None]  # (E, m, n, 3): the point at z = 0 from each box centre, world
    o = (d[..., None, :] @ rot[:, None])[..., 0, :]  # (E, m, n, 3) in each box's frame
    u = rot[:, None, :, 2, :]  # (E, 1, n, 3): the world z axis in each box's frame
    # a face parallel to the line: a tiny slope instead, so a point inside that slab gets an
    # unbounded interval and one outside an interval far from 0 (either way) that the other
    # axes' finite intervals never meet
    u = np.where(np.abs(u) < 1e-9, 1e-9, u)
    t1 = (-half - o) / u
    t2 = (half - o) / u
    lo = np.minimum(t1, t2).max(axis=-1)
    hi = np.maximum(t1, t2).min(axis=-1)
    top = np.where(lo <= hi, hi, 0.0)  # (E, m, n): world z of each box's top on the line
    return np.maximum(top.max(axis=-1), 0.0)


def slope_pose(
    start: float, edge: float, theta: float, psi: float, length: float, thick: float
) -> tuple[np.ndarray, np.ndarray]:
    """((3,) centre, (4,) quaternion wxyz) of a ``length`` x any width x ``thick`` m box laid
    as a slope: its top face rises by ``theta`` (rad) along the heading ``psi`` (rad) from a
    straight low edge (the foot) ``start`` m from the origin along that heading, ``edge`` m
    above the floor, the foot centred on the heading line."""
    cp, sp, ct, st = math.cos(psi), math.sin(psi), math.cos(theta), math.sin(theta)
    up = np.array([ct * cp, ct * sp, st])  # the box's x axis: up the slope
    normal = np.array([-st * cp, -st * sp, ct])  # its z axis: the top face's normal
    foot = np.array([start * cp, start * sp, edge])  # middle of the top face's low edge
    return foot + length / 2 * up - thick / 2 * normal, rpy_to_quat(0.0, -theta, psi)


def box_ids(model: mujoco.MjModel, n: int) -> tuple[np.ndarray, np.ndarray] | None:
    """((n,) geom ids, (n,) mocap ids) of the boxes ``terrain0`` ... in ``model``; None if any
    is missing."""
    geoms = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{PREFIX}{i}") for i in range(n)]
    bodies = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"{PREFIX}{i}") for i in range(n)]
    if min(geoms + bodies, default=0) < 0 or min(model.body_mocapid[bodies], default=0) < 0:
        return None
    return np.array(geoms), model.body_mocapid[bodies].copy()


class Terrain:
    """The boxes of one env, placed anew each episode.

    Args:
        model: the env's ``MjModel``, compiled with :func:`add_boxes` (read only).
        cfg: the terrain config.
    """

    def __init__(self, model: mujoco.MjModel, cfg: TerrainConfig) -> None:
        ids = box_ids(model, cfg.total_boxes)
        if ids is None:
            from melacli.errors import MelaError

            raise MelaError(
                f"env.terrain: the model lacks the {cfg.total_boxes} boxes '{PREFIX}0' ...; "
                "build it with melacli.env.locomotion.load_model(terrain=cfg)"
            )
        self.cfg = cfg
        self.ids, self.mocap = ids
        self.half = model.geom_size[self.ids].copy()  # (n, 3) m
        self.slope_line: tuple[float, float] | None = None
        """This episode's slope as (heading of its rise, rad; its foot's distance from the
        start, m), None when no slope is out (set by :meth:`reset`)."""

    def reset(self, data: mujoco.MjData, parent: np.random.Generator) -> bool:
        """Place (or park) every box in ``data`` for a new episode (a generator seeded from
        ``parent``) around the start, the world origin, where every episode begins; returns
        whether this episode has boxes or a slope. Call after ``mj_resetData``."""
        c = self.cfg
        rng = np.random.default_rng(int(parent.integers(2**63)))
        self.slope_line = None
        on = bool(rng.random() < c.share)
        if on:
            self._place_boxes(data, rng)
        else:
            data.mocap_pos[self.mocap] = [0.0, 0.0, PARK_Z]
            data.mocap_quat[self.mocap] = [1.0, 0.0, 0.0, 0.0]
        if c.slope_share > 0:  # drawn only then (and last), so grounds without keep their seeds
            on = self._place_slope(data, rng) or on
        return on

    def _place_boxes(self, data: mujoco.MjData, rng: np.random.Generator) -> None:
        """Place the ``n_boxes`` boxes (not the slope) at random around the start."""
        c = self.cfg
        n = c.n_boxes
        xy = rng.uniform(-c.field_m, c.field_m, (n, 2))
        yaw = rng.uniform(-math.pi, math.pi, n)
        lim = math.radians(c.max_tilt_deg)
        roll, pitch = rng.uniform(-lim, lim, n), rng.uniform(-lim, lim, n)
        top = rng.uniform(*c.top_m, n)
        if c.ramp_share > 0:  # drawn only then, so grounds without ramps keep their seeds
            ramp = rng.random(n) < c.ramp_share
            slope = np.radians(rng.uniform(*c.ramp_deg, n)) * rng.choice([-1.0, 1.0], n)
            edge = rng.uniform(*c.ramp_edge_m, n)
            roll[ramp], pitch[ramp] = 0.0, slope[ramp]
            # the top face's low edge at `edge`: its highest point is 2 * half-length * sin higher
            top[ramp] = edge[ramp] + 2.0 * self.half[:n][ramp, 0] * np.abs(np.sin(slope[ramp]))
        mat = np.empty(9)
        for i in range(n):
            q = rpy_to_quat(roll[i], pitch[i], yaw[i])
            mujoco.mju_quat2Mat(mat, q)
            reach_z = float(np.abs(mat.reshape(3, 3)[2]) @ self.half[i])  # top corner over centre
            # keep the whole box (any corner, tilted: within its half-diagonal) clear of the start
            need = c.clear_m + float(np.linalg.norm(self.half[i]))
            d = float(np.hypot(*xy[i]))
            if d < need:
                xy[i] = (xy[i] / d if d > 1e-9 else np.array([1.0, 0.0])) * need
            data.mocap_pos[self.mocap[i]] = [xy[i, 0], xy[i, 1], top[i] - reach_z]
            data.mocap_quat[self.mocap[i]] = q

    def _place_slope(self, data: mujoco.MjData, rng: np.random.Generator) -> bool:
        """Lay the slope box (with probability ``slope_share``; else park it); returns whether
        it is out. Its top face's low edge (the foot) runs across the heading ``psi`` at
        ``slope_start_m`` from the start, ``slope_edge_m`` above the floor, and the face rises
        by ``slope_deg`` away from the start."""
        c = self.cfg
        k = self.mocap[c.n_boxes]
        on = bool(rng.random() < c.slope_share)
        theta = math.radians(rng.uniform(*c.slope_deg))
        psi = rng.uniform(-math.pi, math.pi)
        start, edge = rng.uniform(*c.slope_start_m), rng.uniform(*c.slope_edge_m)
        if not on:
            data.mocap_pos[k] = [0.0, 0.0, PARK_Z]
            data.mocap_quat[k] = [1.0, 0.0, 0.0, 0.0]
            return False
        self.slope_line = (psi, start)
        length, _, thick = c.slope_size_m
        data.mocap_pos[k], data.mocap_quat[k] = slope_pose(start, edge, theta, psi, length, thick)
        return True

    def ground(self, data: mujoco.MjData, xy: np.ndarray) -> np.ndarray:
        """(m,) ground heights (m) under the points ``xy`` (m, 2) in this env
        (:func:`ground_heights`)."""
        rot = data.geom_xmat[self.ids].reshape(1, -1, 3, 3)
        return ground_heights(data.geom_xpos[None, self.ids], rot, self.half, xy[None])[0]

    def placed(self, data: mujoco.MjData) -> bool:
        """Whether the boxes are out in ``data`` (this episode has boxes), not parked."""
        return bool(np.any(data.mocap_pos[self.mocap, 2] > PARK_Z / 2))
