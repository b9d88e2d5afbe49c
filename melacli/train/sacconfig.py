"""The SAC hyper-parameters (table S7, the first author's logs and mela's named additions) as a
strict pydantic model; :class:`melacli.train.sac.SAC` takes one. Imports neither torch nor the
networks, so configs and presets resolve without them."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from melacli.config import StrictModel, split_names
from melacli.env import layout

Hidden = tuple[Annotated[int, Field(ge=1, le=16384)], ...]
"""Hidden layer sizes: each 1 to 16384 units."""

ObsField = Literal["joint_pos", "gravity", "ang_vel", "lin_vel", "phase", "goal"]
"""A named part of the observation (:data:`melacli.env.layout.FIELDS`)."""


class SACConfig(StrictModel):
    """SAC hyper-parameters (table S7 and the first author's logs)."""

    lr: float = Field(default=3e-4, gt=0, le=1.0, description="Adam learning rate (all networks)")
    weight_decay: float = Field(
        default=1e-6, ge=0, le=1.0, description="Adam L2 weight decay on actor and critic weights"
    )
    gamma: float = Field(
        default=0.987, gt=0, lt=1, description="discount factor per 25 Hz policy step"
    )
    tau: float = Field(default=0.001, gt=0, le=1, description="soft target update rate (Polyak)")
    batch_size: int = Field(
        default=128, ge=1, le=1 << 17, description="samples per gradient update"
    )
    buffer_size: int = Field(
        default=1_000_000, ge=1, le=100_000_000, description="replay buffer capacity (transitions)"
    )
    warmup: int = Field(
        default=10_000, ge=0, description="transitions collected with random actions before updates"
    )
    log_std_min: float = Field(
        default=math.log(0.2),
        ge=-20,
        le=2,
        description="lower bound of the policy log-std (ln 0.2)",
    )
    log_std_max: float = Field(
        default=math.log(0.5),
        ge=-20,
        le=2,
        description="upper bound of the policy log-std (ln 0.5)",
    )
    smoothing_coef: float = Field(
        default=2.0,
        ge=0,
        description="weight of the smoothing loss J = ||mu(s) - q||_2 (eq. 1); 0 = off",
    )
    warmup_actions: Literal["uniform", "policy"] = Field(
        default="uniform",
        description="warm-up actions: uniform in [-1, 1] or the (initial) policy's own samples",
    )
    actor_delay: int = Field(
        default=0,
        ge=0,
        description="first updates that train the critics only (actor and temperature frozen)",
    )
    prior_coef: float = Field(
        default=0.0,
        ge=0,
        le=1e4,
        description="weight of the prior term: mean squared distance (summed over the 12 "
        "actions) of the deterministic action from the initial actor's (0: off, the paper)",
    )
    prior_symmetric: bool = Field(
        default=False,
        description="the prior term's target is the initial actor made mirror-symmetric, "
        "(pi0(s) + M pi0(M s)) / 2, instead of pi0(s): with sac.mirror the learned policy is "
        "pushed towards symmetry and an asymmetric start (a left/right bias) is not held "
        "against it",
    )
    prior_updates: int = Field(
        default=0,
        ge=0,
        description="actor updates over which prior_coef falls linearly to 0 (0: constant)",
    )
    prior_free_goal_m: float = Field(
        default=0.0,
        ge=0,
        le=20,
        description="the prior term leaves out the states whose observed goal lies within this "
        "distance of the trunk (m): near the goal the wanted behaviour (stop, turn on the spot) "
        "is not the initial policy's trot; 0: the prior term on every state",
    )
    init_alpha: float = Field(default=0.1, gt=0, le=100, description="initial entropy temperature")
    target_entropy: float | None = Field(
        default=None, description="entropy target of the temperature loss; None = -act_dim"
    )
    updates_per_step: float = Field(
        default=1.0,
        gt=0,
        le=64,
        description="gradient updates per environment step (UTD, may be < 1)",
    )
    actor_hidden: Hidden = Field(
        default=(256, 256), min_length=1, description="expert network hidden sizes"
    )
    gate_hidden: Hidden = Field(
        default=(128, 128), min_length=1, description="gating network hidden sizes"
    )
    expert_obs: tuple[ObsField, ...] = Field(
        default=layout.EXPERT_FIELDS,
        min_length=1,
        description="what the experts (and the synthesised network) observe; the paper: all "
        "but the goal (23 inputs). Stage 2 may add fields the stage-1 experts lacked: their "
        "weights from those inputs start at zero",
    )
    gate_obs: tuple[ObsField, ...] = Field(
        default=layout.GATE_FIELDS,
        min_length=1,
        description="what the gate observes; the paper: gravity, angular and linear velocity "
        "and the goal (11 inputs)",
    )
    actor_lr_scale: float = Field(
        default=1.0,
        gt=0,
        le=100,
        description="the actor's (experts') learning rate as a multiple of lr (critics: lr)",
    )
    gate_lr_scale: float = Field(
        default=1.0, gt=0, le=100, description="the gate's learning rate as a multiple of lr"
    )
    mirror: float = Field(
        default=0.0,
        ge=0,
        le=1,
        description="share of each batch's transitions replaced by their left/right mirror "
        "images (melacli.env.symmetry; 0: off, the paper)",
    )
    gate_balance: float = Field(
        default=0.0,
        ge=0,
        le=100,
        description="weight of the gate's load-balancing loss, KL(batch-mean gate || uniform) "
        "in nats (0: off, the paper)",
    )
    gate_prior: float = Field(
        default=0.0,
        ge=0,
        le=100,
        description="weight of the gate's prior term, mean KL(initial gate || gate) over the "
        "batch in nats: keeps each state routed to the experts the fitted gate chose "
        "(gate_init), so the copies keep their own skills; 0: off (the paper)",
    )
    critic_hidden: Hidden = Field(
        default=(256, 256), min_length=1, description="hidden sizes of each Q network"
    )
    autocast_bf16: bool = Field(
        default=False,
        description="run forward/backward under bf16 autocast (fp32 master weights) where the "
        "device has native bf16 (CPU: AVX-512 BF16 or AMX; CUDA: bf16 support); fp32 elsewhere, "
        "where emulated bf16 is many times slower (the run's meta.json records which ran)",
    )
    fused_adam: bool = Field(default=True, description="use the fused Adam kernel where available")
    device: str = Field(default="cpu", description="torch device: cpu or cuda[:N]")

    @field_validator("expert_obs", "gate_obs", mode="before")
    @classmethod
    def _split_names(cls, v: object) -> object:
        """``--set sac.gate_obs=joint_pos,gravity`` or ``=[joint_pos,gravity]``: a list."""
        return split_names(v)

    @model_validator(mode="after")
    def _check_obs_fields(self) -> SACConfig:
        for name in ("expert_obs", "gate_obs"):
            fields = getattr(self, name)
            if len(set(fields)) != len(fields):
                raise ValueError(f"{name} names a field twice: {list(fields)}")
        return self

    @property
    def expert_index(self) -> list[int]:
        """Observation indices the experts read (layout order)."""
        return layout.index_of(self.expert_obs)

    @property
    def gate_index(self) -> list[int]:
        """Observation indices the gate reads (layout order)."""
        return layout.index_of(self.gate_obs)

    @model_validator(mode="after")
    def _check_log_std_bounds(self) -> SACConfig:
        if not self.log_std_min < self.log_std_max:
            raise ValueError(f"log_std_min ({self.log_std_min}) must be below log_std_max")
        # the squashed Gaussian's entropy is at most act_dim * (log_std_max + ln sqrt(2 pi e));
        # a target above that can never be met and the temperature grows without bound
        top = layout.ACT_DIM * (self.log_std_max + 0.5 * math.log(2 * math.pi * math.e))
        target = -float(layout.ACT_DIM) if self.target_entropy is None else self.target_entropy
        if target >= top:
            raise ValueError(
                f"target_entropy {target:g} is unreachable with log_std_max {self.log_std_max:g} "
                f"(entropy at most {top:.1f} nats): set sac.target_entropy below {top - 2:.0f}"
            )
        return self
