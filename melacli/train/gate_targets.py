"""The stage-2 gate fit's target weights per state (:func:`melacli.train.gate_init.fit_skills`).

Each function maps a batch of states (gate weights, labels, goals or observations) to (B, N)
target weights over the N experts: fall-recovery copies 0..N/2-1, trotting copies N/2..N-1.

- :func:`skill_targets`: the labelled group, split as the gate's random initialisation did;
- :func:`steer_split` / :func:`steer_targets`: inside the group, a left and a right steering
  copy lead for goals beyond ``steer_deg`` to their side;
- :func:`specialise_targets`: one copy per skill (``gate_init.specialise``);
- :func:`group_weights`: the weights summed per group (the fit's accuracy).
"""

from __future__ import annotations

import torch

from melacli.env import layout
from melacli.env.layout import LATERAL_GY, UPSIDE_DOWN_GZ


def group_weights(alpha: torch.Tensor, half: int) -> torch.Tensor:
    """(B, N) gate weights -> (B, 2) summed weights of [fall-recovery copies, trotting copies]."""
    return torch.stack([alpha[:, :half].sum(-1), alpha[:, half:].sum(-1)], dim=-1)


def skill_targets(alpha0: torch.Tensor, labels: torch.Tensor, half: int) -> torch.Tensor:
    """(B, N) fit targets: the initial weights ``alpha0`` of the labelled group's copies,
    renormalised to sum to 1 (0 on the other group); labels (B,) 0 = fall recovery."""
    in_group = torch.zeros_like(alpha0, dtype=torch.bool)
    in_group[:, :half] = (labels == 0)[:, None]
    in_group[:, half:] = (labels == 1)[:, None]
    t = torch.where(in_group, alpha0, torch.zeros_like(alpha0))
    return t / t.sum(-1, keepdim=True)


def steer_split(
    goal_xy: torch.Tensor,
    half: int,
    steer_deg: float,
    width_deg: float = 10.0,
    floor: float = 0.05,
    top: float = 0.85,
) -> torch.Tensor:
    """(B, 2) goals in the heading frame -> (B, half) split of a group's weight over its copies:
    copy 0 leads (up to ``top``) for goals left of ``steer_deg``, copy 1 for goals right of it
    (a sigmoid of ``width_deg`` in bearing above a ``floor`` share), the rest share what is
    left; straight ahead neither steering copy leads. Needs ``half >= 3``."""
    bearing = torch.rad2deg(torch.atan2(goal_xy[:, 1], goal_xy[:, 0]))
    lead = top - floor
    left = floor + lead * torch.sigmoid((bearing - steer_deg) / width_deg)
    right = floor + lead * torch.sigmoid((-bearing - steer_deg) / width_deg)
    rest = ((1.0 - left - right) / (half - 2)).clamp_min(0.0)
    split = torch.cat([left[:, None], right[:, None], rest[:, None].expand(-1, half - 2)], -1)
    return split / split.sum(-1, keepdim=True)


def steer_targets(
    goal_xy: torch.Tensor,
    labels: torch.Tensor,
    half: int,
    steer_deg: float,
    width_deg: float = 10.0,
    floor: float = 0.05,
    top: float = 0.85,
) -> torch.Tensor:
    """(B, N) fit targets with :func:`steer_split` inside the labelled group."""
    split = steer_split(goal_xy, half, steer_deg, width_deg, floor, top)
    zero = torch.zeros_like(split)
    fr = (labels == 0)[:, None]
    return torch.cat([torch.where(fr, split, zero), torch.where(fr, zero, split)], -1)


def specialise_targets(
    steer: torch.Tensor,
    obs: torch.Tensor,
    labels: torch.Tensor,
    half: int,
    goal_reached: float,
    floor: float,
    near_leads_all: bool = False,
) -> torch.Tensor:
    """(B, N) fit targets seeded by skill from ``steer`` (:func:`steer_targets`'s, (B, N)) and
    the states ``obs`` (B, 25): fallen rows put ``1 - (half - 1) * floor`` on copy 0 when
    upside down (g_z > ``UPSIDE_DOWN_GZ``), copy 1 on a side (|g_y| > ``LATERAL_GY``), else
    copy 2, and ``floor`` on the others; upright rows keep the steering copies' shares and give
    what is left to trotting copy ``half + 2`` within ``goal_reached`` (m) of the goal and
    ``half + 3`` farther (``floor`` to the other); with ``near_leads_all`` (``stop_spin``)
    copy ``half + 2`` also takes the steering copies' shares near the goal (``floor`` each).
    Needs ``half == 4``."""
    g = obs[:, layout.FIELDS["gravity"]]
    lead = torch.where(
        g[:, 2] > UPSIDE_DOWN_GZ,
        torch.zeros_like(labels),
        torch.where(
            g[:, 1].abs() > LATERAL_GY, torch.ones_like(labels), 2 * torch.ones_like(labels)
        ),
    )
    fallen = torch.full((len(obs), half), floor)
    fallen.scatter_(1, lead[:, None], 1.0 - (half - 1) * floor)
    up = steer[:, half:].clone()
    rest = 1.0 - up[:, 0] - up[:, 1]
    goal = obs[:, layout.FIELDS["goal"]]
    near = goal.square().sum(-1) <= goal_reached**2
    if near_leads_all:
        for k in (0, 1):
            up[:, k] = torch.where(near, torch.full_like(rest, floor), up[:, k])
        rest = 1.0 - up[:, 0] - up[:, 1]
    up[:, 2] = torch.where(near, rest - floor, torch.full_like(rest, floor)).clamp_min(0.0)
    up[:, 3] = torch.where(near, torch.full_like(rest, floor), rest - floor).clamp_min(0.0)
    up = up / up.sum(-1, keepdim=True)
    zero = torch.zeros_like(up)
    fr = (labels == 0)[:, None]
    return torch.cat([torch.where(fr, fallen, zero), torch.where(fr, zero, up)], -1)
