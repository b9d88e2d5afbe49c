"""The one observation layout every task and every expert shares (paper table S5).

All experts have the same input structure so that stage-1 weights transfer into stage-2 slots; a
task zeroes (masks) the parts it does not use. The environment observation is a flat float32
vector of ``OBS_DIM`` entries:

====================  ========  ========================================================
name                  slice     meaning, units
====================  ========  ========================================================
joint_pos             0:12      measured joint positions q (rad), order of ``JOINT_NAMES``
gravity               12:15     unit gravity vector in the body frame (upright: [0, 0, -1])
ang_vel               15:18     body angular velocity in the body frame (rad/s)
lin_vel               18:21     base linear velocity in the heading (yaw) frame (m/s); with
                                ``env.lin_vel_frame = "command"`` in the frame of the
                                desired velocity's direction instead
phase                 21:23     gait phase vector (sin 2 pi t/T, cos 2 pi t/T), fig. S23
goal                  23:25     goal position, horizontal, in the heading frame (m)
====================  ========  ========================================================

The experts (and the synthesised MELA network) see ``obs[EXPERT_SLICE]`` (23 entries: all but
the goal); the gate sees ``obs[GATE_INDEX]`` (11 entries: gravity, angular and linear velocity,
goal), matching the authors' logs (experts 23 inputs, gate 11).
"""

from __future__ import annotations

import numpy as np

FIELDS: dict[str, slice] = {
    "joint_pos": slice(0, 12),
    "gravity": slice(12, 15),
    "ang_vel": slice(15, 18),
    "lin_vel": slice(18, 21),
    "phase": slice(21, 23),
    "goal": slice(23, 25),
}
OBS_DIM = 25
ACT_DIM = 12

EXPERT_FIELDS = ("joint_pos", "gravity", "ang_vel", "lin_vel", "phase")
GATE_FIELDS = ("gravity", "ang_vel", "lin_vel", "goal")

EXPERT_SLICE = slice(0, 23)
EXPERT_DIM = 23
GATE_INDEX = np.concatenate([np.arange(FIELDS[f].start, FIELDS[f].stop) for f in GATE_FIELDS])
GATE_DIM = int(GATE_INDEX.size)
JOINT_POS_SLICE = FIELDS["joint_pos"]

UPSIDE_DOWN_GZ = 0.0
"""The gravity field's z above this: upside down (the body's up axis below the horizon, tilt
over 90 deg). Shared by the analysis' back-righting rule and the gate fit's specialisation."""
LATERAL_GY = 0.7
"""The gravity field's |y| above this: lying on a side (roll beyond about 45 deg). Shared by
the analysis' lateral-rolling rule and the gate fit's specialisation."""


def index_of(fields: tuple[str, ...] | list[str]) -> list[int]:
    """Observation indices of ``fields``, in layout order whatever the order given.

    ``index_of(EXPERT_FIELDS) == list(range(23))``; ``index_of(GATE_FIELDS)`` is ``GATE_INDEX``.
    """
    unknown = [f for f in fields if f not in FIELDS]
    if unknown:
        raise ValueError(f"unknown observation field {unknown[0]!r}; choose from {list(FIELDS)}")
    return [i for f, s in FIELDS.items() if f in fields for i in range(s.start, s.stop)]


def goal_ahead(distance_m: float) -> dict[int, float] | None:
    """The goal entries' values for a goal ``distance_m`` straight ahead (``{23: d, 24: 0}``),
    None for 0: what a trotting expert trained with ``env.trot_goal_m`` sees when on course."""
    if distance_m <= 0:
        return None
    g = FIELDS["goal"].start
    return {g: float(distance_m), g + 1: 0.0}


def fields_of(index: list[int]) -> list[str]:
    """The fields whose every entry ``index`` holds (the inverse of :func:`index_of`)."""
    held = set(index)
    return [f for f, s in FIELDS.items() if held >= set(range(s.start, s.stop))]


def field_names() -> list[str]:
    """One name per observation entry, e.g. ``joint_pos[3]``, ``gravity[z]``."""
    names: list[str] = []
    for f, s in FIELDS.items():
        n = s.stop - s.start
        if f in ("gravity", "ang_vel", "lin_vel"):
            names += [f"{f}[{c}]" for c in "xyz"]
        elif f == "phase":
            names += ["phase[sin]", "phase[cos]"]
        elif f == "goal":
            names += ["goal[x]", "goal[y]"]
        else:
            names += [f"{f}[{i}]" for i in range(n)]
    return names


def mask_for(fields: tuple[str, ...]) -> np.ndarray:
    """Float mask (OBS_DIM,) with 1 on the entries of ``fields`` and 0 elsewhere."""
    m = np.zeros(OBS_DIM, dtype=np.float32)
    for f in fields:
        m[FIELDS[f]] = 1.0
    return m
