"""Left/right mirror symmetry of the robot, its observation and its action.

The Jueying model is mirror-symmetric about its sagittal (x-z) plane, so every transition
``(s, a, r, s')`` has a mirror image ``(M s, M a, r, M s')`` that the same physics produces with
the same reward (every reward term of table S3 is a norm, a contact count or a height, and the
reference trot maps onto itself with the legs swapped half a period later). Training on both
(``sac.mirror``) is the data-augmentation form of a symmetric policy; a policy that is not
symmetric turns one way more than the other and drifts in heading on a straight trot.

The mirror ``M`` in the body frame, ``y -> -y``:

- legs: FL <-> FR, HL <-> HR (``robot.LEGS`` order); hip roll changes sign, hip pitch and knee
  do not (every hip-roll axis is +x in ``robots/jueying/jueying.xml`` and the roll bounds are
  symmetric, so an action in [-1, 1] also only changes sign);
- gravity and linear velocity (polar vectors): ``(x, y, z) -> (x, -y, z)``;
- angular velocity (an axial vector): ``(x, y, z) -> (-x, y, -z)``;
- the gait phase: the mirror of diagonal FL+HR is FR+HL, the other diagonal, half a period
  away, so ``(sin, cos) -> (-sin, -cos)``;
- the goal: ``(x, y) -> (x, -y)``.

Both maps are signed permutations (``out = sign * x[..., perm]``) and involutions.
"""

from __future__ import annotations

import numpy as np

from melacli.env import layout, robot

_SWAP_LEG = {"FL": "FR", "FR": "FL", "HL": "HR", "HR": "HL"}
_FLIP_KIND = {"HipX": -1.0, "HipY": 1.0, "Knee": 1.0}


def _joint_mirror() -> tuple[np.ndarray, np.ndarray]:
    """(12,) permutation and (12,) sign of the joint mirror in ``robot.JOINT_NAMES`` order."""
    names = list(robot.JOINT_NAMES)
    perm, sign = [], []
    for name in names:
        leg, kind = name.split("_")
        perm.append(names.index(f"{_SWAP_LEG[leg]}_{kind}"))
        sign.append(_FLIP_KIND[kind])
    return np.array(perm), np.array(sign)


def _obs_mirror() -> tuple[np.ndarray, np.ndarray]:
    """(OBS_DIM,) permutation and sign of the observation mirror."""
    perm = np.arange(layout.OBS_DIM)
    sign = np.ones(layout.OBS_DIM)
    jp, js = _joint_mirror()
    q = layout.FIELDS["joint_pos"]
    perm[q] = q.start + jp
    sign[q] = js
    per_field = {
        "gravity": (1.0, -1.0, 1.0),
        "lin_vel": (1.0, -1.0, 1.0),
        "ang_vel": (-1.0, 1.0, -1.0),
        "phase": (-1.0, -1.0),
        "goal": (1.0, -1.0),
    }
    for field, s in per_field.items():
        sign[layout.FIELDS[field]] = s
    return perm, sign


ACT_PERM, ACT_SIGN = _joint_mirror()
"""Action (and joint) mirror: ``mirrored = ACT_SIGN * a[..., ACT_PERM]``."""
OBS_PERM, OBS_SIGN = _obs_mirror()
"""Observation mirror: ``mirrored = OBS_SIGN * obs[..., OBS_PERM]``."""


def mirror_obs(obs: np.ndarray) -> np.ndarray:
    """Mirror image of observations (..., OBS_DIM)."""
    return OBS_SIGN * obs[..., OBS_PERM]


def mirror_action(action: np.ndarray) -> np.ndarray:
    """Mirror image of actions (..., 12) in [-1, 1] (or of joint angles, rad)."""
    return ACT_SIGN * action[..., ACT_PERM]
