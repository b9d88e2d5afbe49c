"""How the stage-2 gate starts: random (the paper), uniform, or fitted to the two skills.

With the paper's random gate, the synthesised network at the first step is a near-uniform
average of four fall-recovery and four trotting copies' *parameters*, which is neither policy:
the robot falls, the critic learns from falls, and the gate collapses onto the one expert that
best survives them (measured: entropy 2.07 -> 1.6 nats within 20k samples, see CHANGELOG).

``mode = "skills"`` fits the gate before SAC so that the synthesised network starts as the
fall-recovery expert while the robot is down and as the trotting expert while it is up:

1. collect states of the co-training task with a switch between the two stage-1 experts
   (fall recovery while tilted over ``fallen_tilt_deg`` or below ``fallen_height`` of the target
   height, trotting otherwise), with a little action noise so nearby states are covered;
2. fit the gate by cross-entropy to a target that puts the whole weight on the group the switch
   chose (fall-recovery copies 0..N/2-1, trotting copies N/2..N-1) and splits it among the
   group's copies as the gate's random initialisation did for that state.

With ``steer = true`` the split inside a group is instead seeded by the goal's bearing: the
first copy of each group leads for goals to the left, the second for goals to the right. The
synthesised network does not see the goal (table S5), so only copies whose weights depend on
the goal can learn to turn towards it; this gives SAC's gradients that dependence from the first
update instead of waiting for it to emerge.

Without it, keeping the random split matters twice: a fit of the group sums alone drives one
copy per group to take everything (the softmax gradient favours the copy that already leads;
measured: gate entropy 0.14 nats after the fit), and the identical copies need different
weights to receive different gradients and specialise.
``mode = "uniform"`` zeroes the gate's last layer (every alpha_n = 1/N at the start).

The trotting copies fitted to a steering or in-place reference before this fit (``steer_turn``,
``steer_spin``, ``steer_goal``, ``stop_copy``) are :mod:`melacli.train.copies`; the fit's
per-state target weights (by skill, steering side, specialisation) are
:mod:`melacli.train.gate_targets`.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import torch
from pydantic import Field, field_validator, model_validator

from melacli.config import StrictModel
from melacli.env import layout
from melacli.env.config import EnvConfig
from melacli.train.gate_targets import (
    group_weights,
    skill_targets,
    specialise_targets,
    steer_targets,
)


class GateInitConfig(StrictModel):
    """The stage-2 gate's initialisation (``mode = "random"``: the paper's)."""

    mode: Literal["random", "uniform", "skills"] = Field(
        "random",
        description="random: the paper's; uniform: last layer zeroed (alpha = 1/N); "
        "skills: fitted to pick the fall-recovery copies when fallen, trotting ones when up",
    )
    samples: int = Field(20_000, ge=1, le=2_000_000, description="states collected for 'skills'")
    updates: int = Field(2000, ge=1, le=1_000_000, description="gradient steps of the fit")
    batch_size: int = Field(512, ge=1, le=65536, description="states per gradient step")
    lr: float = Field(1e-3, gt=0, le=1.0, description="Adam learning rate of the fit")
    noise: float = Field(
        0.05, ge=0, le=2.0, description="pre-tanh action noise while collecting (covers states)"
    )
    steer: bool = Field(
        False,
        description="'skills' also seeds steering: in each group the first copy leads for goals "
        "to the left, the second for goals to the right (so they receive different gradients)",
    )
    steer_turn: float = Field(
        0.0,
        ge=0,
        le=3.0,
        description="with steer: first fit the trotting group's two steering copies to the "
        "reference trot steering left / right by differential stride of this factor "
        "(ReferenceGait.joint_reference turn; 0: off, copies stay the trotting expert)",
    )
    steer_spin: float = Field(
        0.0,
        ge=0,
        le=3.0,
        description="with steer: the steering copies' reference also steps sideways for a trunk "
        "turning at this rate (rad/s; ReferenceGait.joint_reference spin; 0: off)",
    )
    steer_stride: float = Field(
        1.0,
        ge=0,
        le=1.0,
        description="with steer: the forward stride scale of the steering copies' reference "
        "(1: turning while trotting on; 0: turning on the spot)",
    )
    steer_hold: bool = Field(
        True,
        description="with steer: the steering copies' reference also carries the trotting "
        "env's heading-holding turn (env.gait.heading_gain), which works against the turn as "
        "the heading leaves the desired one; false: the steering reference alone",
    )
    steer_goal: bool = Field(
        False,
        description="with steer: fit the two steering copies to target following's own "
        "reference on that task's states (turning towards the goal, and on the spot near it "
        "with env.gait.spin_rate; the copies read the goal) instead of a fixed left / right "
        "turn (steer_turn, steer_spin, steer_stride are then added to it)",
    )
    specialise: bool = Field(
        False,
        description="with steer: the other copies are seeded by skill too, so each starts "
        "with its own data: fall-recovery copies 0 / 1 / 2 lead upside down / on a side / "
        "otherwise fallen, trotting copy N/2+2 within env.goal_reached of the goal and N/2+3 "
        "farther (needs 8 experts; the copies of a group are equal, so the initial policy "
        "does not change)",
    )
    steer_blend: tuple[float, ...] = Field(
        (),
        max_length=8,
        description="with steer_turn / steer_spin: fit each steering copy inside its "
        "parameter blend with the trotting expert at these shares s (each in (0, 1]), to turn "
        "at s of the full rate there (() : the copy is fitted alone; measured: alone, the "
        "right copy lost its turn at a 0.5 share while the left kept it)",
    )
    stop_copy: bool = Field(
        False,
        description="with specialise: trotting copy N/2+2 (the one that leads within "
        "env.goal_reached of the goal) is first fitted to the reference trot on the spot "
        "(forward stride stop_stride, no turn), so a robot at its goal can trot in place "
        "instead of on (every expert trots forward: measured, policies circle a near goal)",
    )
    stop_stride: float = Field(
        0.14,
        ge=0,
        le=1.0,
        description="the stop copy's reference forward stride scale: 0.14 trots in place "
        "(the reference replayed open loop with the quick gait for 12 s: stride 0 walks back "
        "0.9-1.05 m, 0.14 moves -0.02 to +0.08 m; stride 1 goes 6.5-6.7 m)",
    )
    stop_spin: float = Field(
        0.0,
        ge=0,
        le=3.0,
        description="with stop_copy: the copy in place also turns towards the goal, fitted on "
        "target following's own reference near the goal (env.gait.spin_rate = this, "
        "spin_stride = stop_stride), and it leads at any bearing within env.goal_reached "
        "(the steering copies at steer_floor there); 0: it trots straight in place",
    )
    steer_samples: int = Field(
        20_000, ge=1, le=2_000_000, description="states of each steering copy's fit"
    )
    steer_deg: float = Field(
        20.0, gt=0, le=180, description="goal bearing (deg) at which a steering copy leads"
    )
    steer_max: float = Field(
        0.85, gt=0.5, le=0.99, description="weight share a steering copy takes far to its side"
    )
    steer_collect: bool = Field(
        False,
        description="with steering copies: drive the gate fit's rollouts with the side's copy "
        "when the goal is beyond steer_deg (the fit then sees turning states)",
    )
    steer_width_deg: float = Field(
        10.0, gt=0, le=90, description="width of the steering copies' sigmoid in bearing (deg)"
    )
    steer_floor: float = Field(
        0.05, ge=0, le=0.1, description="weight share a steering copy keeps away from its side"
    )
    fallen_tilt_deg: float = Field(
        30.0, gt=0, le=180, description="the switch uses fall recovery above this trunk tilt"
    )
    fallen_height: float = Field(
        0.7,
        gt=0,
        le=2.0,
        description="... or below this fraction of env.target_height (trunk height)",
    )

    @field_validator("steer_blend")
    @classmethod
    def _shares_in_unit_interval(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0.0 < s <= 1.0 for s in v):
            raise ValueError(f"every share must be in (0, 1], got {list(v)}")
        return v

    @model_validator(mode="after")
    def _blend_needs_a_fixed_turn(self) -> GateInitConfig:
        if self.steer_blend and self.steer_goal:
            raise ValueError(
                "steer_blend fits a fixed left / right turn; set steer_goal=false or steer_blend=[]"
            )
        return self

    @model_validator(mode="after")
    def _stop_copy_needs_specialise(self) -> GateInitConfig:
        if self.stop_copy and not (self.steer and self.specialise):
            raise ValueError(
                "stop_copy leads through specialise's near-goal copy; set steer=true and "
                "specialise=true, or stop_copy=false"
            )
        return self


def is_fallen(tilt_rad: float, height_m: float, cfg: GateInitConfig, target_height: float) -> bool:
    """The switch's rule: tilted over ``fallen_tilt_deg`` or lower than ``fallen_height``."""
    return tilt_rad > math.radians(cfg.fallen_tilt_deg) or height_m < (
        cfg.fallen_height * target_height
    )


@torch.no_grad()
def collect(
    env_cfg: EnvConfig,
    fall_recovery: torch.nn.Module,
    trotting: torch.nn.Module,
    cfg: GateInitConfig,
    seed: int,
    steering: tuple[torch.nn.Module, torch.nn.Module] | None = None,
    stop: torch.nn.Module | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Roll out the switch between the two experts on ``env_cfg``'s task.

    With ``steering`` (the fitted left and right steering copies), an upright robot whose goal
    lies more than ``steer_deg`` to one side is driven by that side's copy instead of the
    trotting expert, so the fit also sees the states of turning (yaw rates, sideways steps)
    that the gate will meet once it steers. With ``stop`` (the on-the-spot copy), an upright
    robot within ``env_cfg.goal_reached`` of its goal that no steering copy drives is driven
    by it (with ``stop_spin``, steering or not), so the fit sees the states of trotting in
    place.

    Returns (observations (N, 25) float32, labels (N,) int64: 0 = fall recovery, 1 = trotting).
    Deterministic in ``seed``.
    """
    from melacli.env.locomotion import LocomotionEnv

    env = LocomotionEnv(env_cfg.task, env_cfg)
    rng = np.random.default_rng(seed)
    obs_list: list[np.ndarray] = []
    labels: list[int] = []
    obs, _ = env.reset(seed=seed)
    episode = 0
    while len(obs_list) < cfg.samples:
        fallen = is_fallen(
            env.physics.tilt(), float(env.physics.base_pos()[2]), cfg, env_cfg.target_height
        )
        net = fall_recovery if fallen else trotting
        if not fallen and (steering is not None or stop is not None):
            gx, gy = (float(v) for v in obs[layout.FIELDS["goal"]])
            bearing = math.degrees(math.atan2(gy, gx))
            near = stop is not None and math.hypot(gx, gy) <= env_cfg.goal_reached
            if near and cfg.stop_spin > 0:  # the copy in place turns: it leads near the goal
                net = stop
            elif steering is not None and abs(bearing) > cfg.steer_deg:
                net = steering[0] if bearing > 0 else steering[1]
            elif near:
                net = stop
        mean = net(torch.from_numpy(obs)[None])[0][0].double().numpy()
        obs_list.append(obs)
        labels.append(0 if fallen else 1)
        action = np.tanh(mean + cfg.noise * rng.standard_normal(mean.shape))
        obs, _, term, trunc, _ = env.step(action.astype(np.float32))
        if term or trunc:
            episode += 1
            obs, _ = env.reset(seed=seed + episode)
    env.close()
    return np.asarray(obs_list, np.float32), np.asarray(labels, np.int64)


def fit_skills(
    actor: Any,
    obs: np.ndarray,
    labels: np.ndarray,
    cfg: GateInitConfig,
    seed: int,
    goal_reached: float = 0.3,
) -> dict[str, float]:
    """Fit ``actor.gate`` in place so its group weights follow ``labels``; only the gate moves.

    Returns ``gate_init/loss_start`` and ``gate_init/loss_end`` (mean cross-entropy to
    :func:`skill_targets`, nats), ``gate_init/entropy`` (mean gate entropy after the fit, nats),
    ``gate_init/accuracy`` (share of states whose chosen group gets > 1/2 of the weight),
    ``gate_init/fallen_share`` and ``gate_init/samples``.
    """
    from melacli.train.imitation import minibatch_fit

    half = actor.n_experts // 2
    x, y = torch.from_numpy(obs), torch.from_numpy(labels)
    with torch.no_grad():
        if cfg.steer:
            if half < 3:
                from melacli.errors import MelaError

                raise MelaError(
                    f"gate_init.steer: needs 3 copies per group (experts >= 6, got {2 * half}); "
                    "set more experts or gate_init.steer=false"
                )
            goal = x[:, layout.FIELDS["goal"]]
            target = steer_targets(
                goal, y, half, cfg.steer_deg, cfg.steer_width_deg, cfg.steer_floor, cfg.steer_max
            )
            if cfg.specialise:
                if half != 4:
                    from melacli.errors import MelaError

                    raise MelaError(
                        f"gate_init.specialise: needs 8 experts (got {2 * half}); set "
                        "experts=8 or gate_init.specialise=false"
                    )
                target = specialise_targets(
                    target, x, y, half, goal_reached, cfg.steer_floor, cfg.stop_spin > 0
                )
        else:
            target = skill_targets(actor.gate_weights(x), y, half)

    def loss_of(idx: torch.Tensor) -> torch.Tensor:
        log_alpha = torch.log_softmax(actor.gate.logits(actor.gate_in(x[idx])), dim=-1)
        return -(target[idx] * log_alpha).sum(-1).mean()

    params = list(actor.gate.parameters())
    start, end = minibatch_fit(loss_of, params, len(x), cfg.updates, cfg.batch_size, cfg.lr, seed)
    with torch.no_grad():
        a = actor.gate_weights(x)
        g = group_weights(a, half)
        acc = float((g.gather(1, y[:, None])[:, 0] > 0.5).float().mean())
        ent = float(-(a * torch.log(a.clamp_min(1e-12))).sum(-1).mean())
    if not math.isfinite(end):
        raise RuntimeError("gate_init: the fit diverged (non-finite loss)")
    return {
        "gate_init/samples": float(len(x)),
        "gate_init/fallen_share": float((y == 0).float().mean()),
        "gate_init/loss_start": start,
        "gate_init/loss_end": end,
        "gate_init/accuracy": acc,
        "gate_init/entropy": ent,
    }


def uniform(actor: Any) -> None:
    """Zero the gate's last layer: alpha_n = 1/N for every state until the gate learns."""
    last = actor.gate.net.layers[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.zero_()


def initialise(
    actor: Any,
    cfg: GateInitConfig,
    env_cfg: EnvConfig,
    fall_recovery: torch.nn.Module,
    trotting: torch.nn.Module,
    seed: int,
    trot_goal_m: float = 0.0,
) -> dict[str, float]:
    """Apply ``cfg.mode`` to ``actor``'s gate; returns the fit's figures ({} unless 'skills').
    ``trot_goal_m``: the goal ahead the trotting expert saw in stage 1 (``env.trot_goal_m``)."""
    if cfg.mode == "uniform":
        uniform(actor)
        return {}
    if cfg.mode == "skills":
        figures: dict[str, float] = {}
        steering = None
        from melacli.train.copies import fit_steering_copies, fit_stop_copy

        if cfg.steer and (cfg.steer_turn > 0 or cfg.steer_spin > 0 or cfg.steer_goal):
            copies, fit = fit_steering_copies(actor, cfg, env_cfg, trotting, seed, trot_goal_m)
            figures |= fit
            steering = copies if cfg.steer_collect else None
        stop = None
        if cfg.stop_copy:
            net, fit = fit_stop_copy(actor, cfg, env_cfg, trotting, seed, trot_goal_m)
            figures |= fit
            stop = net if cfg.steer_collect else None
        obs, labels = collect(env_cfg, fall_recovery, trotting, cfg, seed, steering, stop)
        return figures | fit_skills(actor, obs, labels, cfg, seed, env_cfg.goal_reached)
    return {}
