"""Where an episode's goal is and how it moves (:class:`melacli.env.locomotion.LocomotionEnv`).

- :func:`draw_goal`: target following's goal at reset: up the episode's slope
  (``env.terrain.slope_goal_share``), near (``env.goal_near_share``), or anywhere within
  ``env.goal_radius``;
- :func:`uphill_goal`: the first of those, on its own;
- :func:`draw_goal_velocity`: a moving goal's world velocity (``env.goal_motion``);
- :func:`ahead`: trotting's goal, a distance ahead along a heading (``env.trot_goal_m``).

Every draw comes from the env's seeded generator in a fixed order, so one seed gives one goal.
Positions are world (x, y) in m, angles in rad about world z.
"""

from __future__ import annotations

import math

import numpy as np

from melacli.env.config import EnvConfig
from melacli.env.terrain import Terrain


def uphill_goal(
    terrain: Terrain | None, base_xy: np.ndarray, rng: np.random.Generator
) -> np.ndarray | None:
    """(2,) a goal up this episode's slope, ``slope_goal_m`` past its foot straight along its
    heading, in ``slope_goal_share`` of the episodes; None where there is no terrain, no slope
    out this episode, the share 0 (no draw, so the goals of a seed stay) or it was not drawn."""
    if terrain is None or terrain.slope_line is None or terrain.cfg.slope_goal_share <= 0:
        return None
    if rng.random() >= terrain.cfg.slope_goal_share:
        return None
    psi, start = terrain.slope_line
    r = start + rng.uniform(*terrain.cfg.slope_goal_m)
    return base_xy + r * np.array([math.cos(psi), math.sin(psi)])


def draw_goal(
    cfg: EnvConfig, terrain: Terrain | None, base_xy: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """(2,) target following's goal for an episode starting at ``base_xy`` (2,): up the slope
    (:func:`uphill_goal`); else, in ``goal_near_share`` of the episodes, ``goal_near_m`` away;
    else uniform over the disc of ``goal_radius``; at a uniform bearing."""
    uphill = uphill_goal(terrain, base_xy, rng)
    if uphill is not None:
        return uphill
    share = cfg.goal_near_share
    if share > 0 and rng.random() < share:
        r = rng.uniform(*cfg.goal_near_m)
    else:
        r = cfg.goal_radius * np.sqrt(rng.random())
    ang = rng.uniform(-np.pi, np.pi)
    return base_xy + r * np.array([np.cos(ang), np.sin(ang)])


def draw_goal_velocity(cfg: EnvConfig, rng: np.random.Generator) -> np.ndarray:
    """(2,) a moving goal's world velocity (m/s): speed uniform in ``goal_motion``, uniform
    direction."""
    lo, hi = cfg.goal_motion
    speed, ang = rng.uniform(lo, hi), rng.uniform(-np.pi, np.pi)
    return speed * np.array([np.cos(ang), np.sin(ang)])


def ahead(base_xy: np.ndarray, heading: float, distance_m: float) -> np.ndarray:
    """(2,) the point ``distance_m`` ahead of ``base_xy`` along ``heading`` (rad)."""
    return np.array(
        [base_xy[0] + distance_m * math.cos(heading), base_xy[1] + distance_m * math.sin(heading)]
    )


HOLD_RELEASE_M = 0.3
"""The goal_hold anchor is released once the trunk is this much farther (m) from the goal than
``env.goal_reached`` (the goal ran away); nearer, walking off does not free the robot of it."""


def update_hold(offset: np.ndarray, base_xy: np.ndarray, goal: np.ndarray, reach: float) -> None:
    """Advance the ``goal_hold`` anchor in place, one env or a batch alike.

    ``offset`` (2,) or (n, 2): the trunk's position relative to the goal (m) when it came within
    ``reach`` (``env.goal_reached``) of it, NaN while not held; ``base_xy`` and ``goal`` the
    same shapes (m, world). An unheld row within reach is anchored at its current offset; a held
    one farther than ``reach + HOLD_RELEASE_M`` is released."""
    d = np.asarray(base_xy) - np.asarray(goal)
    dist2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]
    held = ~np.isnan(offset[..., 0])
    far = reach + HOLD_RELEASE_M
    release = held & (dist2 > far * far)
    anchor = ~held & (dist2 <= reach * reach)
    offset[release] = np.nan
    offset[anchor] = d[anchor]


def hold_error(offset: np.ndarray, base_xy: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """(2,) or (n, 2) the trunk's displacement (m) from its anchor (``update_hold``), NaN rows
    while not held."""
    return np.asarray(base_xy) - np.asarray(goal) - offset
