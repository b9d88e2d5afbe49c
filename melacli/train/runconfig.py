"""The resolved configuration of a run: environment + learner + loop settings.

``PretrainConfig`` (stage 1) and ``CotrainConfig`` (stage 2) are what presets in
``presets/<stage>/*.toml`` fill in and what every run folder stores as ``config.json``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator

from melacli.config import StrictModel, build_config, split_names
from melacli.env.config import EnvConfig
from melacli.env.tasks import default_env_config_dict
from melacli.errors import MelaError
from melacli.train.gate_init import GateInitConfig
from melacli.train.imitation import ImitationConfig
from melacli.train.sacconfig import SACConfig

STAGES = ("fall-recovery", "trotting", "cotrain")


class TrainConfig(StrictModel):
    """The sample-collection and bookkeeping loop."""

    total_samples: int = Field(1_250_000, ge=1, description="environment samples to collect")
    n_envs: int = Field(4, ge=1, le=1024, description="environments stepped together")
    n_threads: int = Field(
        2, ge=1, le=256, description="threads stepping the environments (env_processes=0)"
    )
    env_processes: int = Field(
        0,
        ge=0,
        le=256,
        description="worker processes stepping the environments, free of the learner's GIL "
        "(0: threads of this process; same results either way)",
    )
    env_path: Literal["batch", "reference"] = Field(
        "batch",
        description="how a step of the envs is computed: batch (observations, rewards and "
        "terminations in numpy over the whole batch) or reference (each env's own "
        "LocomotionEnv.step); equal to 1e-9",
    )
    env_ipc: Literal["shm", "pipe"] = Field(
        "shm",
        description="how env worker processes return a step: shm (shared memory) or pipe "
        "(pickled); same results",
    )
    epoch_samples: int = Field(
        5000, ge=1, description="samples per 'episode' of the paper's curves"
    )
    eval_every: int = Field(50_000, ge=1, description="evaluate every this many samples")
    eval_episodes: int = Field(9, ge=1, description="deterministic episodes per evaluation")
    checkpoint_every: int = Field(50_000, ge=1, description="checkpoint every this many samples")
    snapshot_every: int = Field(
        0,
        ge=0,
        description="also keep the policy every this many samples as "
        "snapshots/policy-<samples>.pt in the run folder (0: off), to pick the best by "
        "scenario: mela eval --policy 'RUN/snapshots/*.pt'",
    )
    log_every: int = Field(5000, ge=1, description="write a metrics row every this many samples")
    seed: int = Field(
        0, ge=0, le=2**31 - 1, description="seed of environments, networks and replay"
    )
    overlap: bool = Field(
        True, description="run SAC updates in a learner thread while the envs step (same results)"
    )
    torch_threads: int = Field(
        1, ge=1, le=256, description="torch intra-op threads (1: the env threads use the rest)"
    )


class PretrainConfig(StrictModel):
    """Stage 1: one expert trained by SAC on one task."""

    env: EnvConfig
    sac: SACConfig = Field(default_factory=SACConfig)
    train: TrainConfig = Field(default_factory=TrainConfig)
    imitation: ImitationConfig = Field(default_factory=ImitationConfig)


class CotrainConfig(StrictModel):
    """Stage 2: N experts initialised from the two stage-1 experts, co-trained with a gate."""

    env: EnvConfig
    sac: SACConfig = Field(default_factory=SACConfig)
    train: TrainConfig = Field(default_factory=lambda: TrainConfig(total_samples=3_000_000))
    architecture: Literal["mela", "moe"] = Field("mela", description="blend parameters or outputs")
    experts: int = Field(8, ge=2, le=64, description="number of experts N (even: half from each)")
    gate_init: GateInitConfig = Field(default_factory=GateInitConfig)
    init: str | None = Field(
        None,
        description="continue this gated policy (run folder, policy file or shipped name such "
        "as mela) instead of building one from the stage-1 experts; --init overrides it",
    )
    init_env: Literal["continued", "defaults"] = Field(
        "continued",
        description="with init: the env the preset and --set change; continued (default): the "
        "continued policy's training env as its file records it, with the goal cap it acts "
        "under (observation.goal_obs_max_m), so a preset names only what it changes; defaults: "
        "the stage's defaults, as a fresh co-training (before 2026-12-24)",
    )
    init_carry: tuple[Literal["critics", "temperature", "replay"], ...] = Field(
        (),
        description="with init a run folder (its checkpoint.pt): the learner state to carry "
        "over instead of starting it fresh: critics (twin Q, targets and their Adam state), "
        "temperature (log alpha and its Adam state; sac.init_alpha is then unused), replay "
        "(its transitions, oldest first, the newest that fit the new buffer); [] (default): "
        "fresh critics, sac.init_alpha, an empty buffer; e.g. --set init_carry=critics,temperature",
    )

    @field_validator("init_carry", mode="before")
    @classmethod
    def _split_carry(cls, v: object) -> object:
        """``--set init_carry=critics,replay`` or ``=[critics,replay]``: a list."""
        return split_names(v)

    @field_validator("init_carry")
    @classmethod
    def _unique_carry(cls, v: tuple[str, ...]) -> tuple[str, ...]:
        if len(set(v)) != len(v):
            raise ValueError(
                f"names a part twice: {v}; list each of critics, temperature, replay once"
            )
        return v


def stage_task(stage: str) -> str:
    """The environment task of a stage."""
    return "target-following" if stage == "cotrain" else stage


def load_run_config(
    stage: str,
    preset: str | None = "paper",
    overrides: list[str] | None = None,
    init: str | Path | None = None,
) -> PretrainConfig | CotrainConfig:
    """Resolve ``stage`` defaults <- preset <- ``--set`` overrides into a validated config.

    A co-training that continues a gated policy (``init``, or the config's own ``init``) with
    ``init_env = "continued"`` resolves again from that policy's training env instead of the
    stage defaults (:func:`continued_env`): a continuation trains in the environment its policy
    learned in, changed only where the preset or ``--set`` says."""
    base: dict[str, Any] = {"env": default_env_config_dict(stage_task(stage))}
    model = CotrainConfig if stage == "cotrain" else PretrainConfig
    cfg = build_config(model, preset, overrides, stage=stage, base=base)
    if isinstance(cfg, CotrainConfig):
        source = init if init is not None else cfg.init
        if source is not None and cfg.init_env == "continued":
            base = {"env": continued_env(source)}
            cfg = build_config(model, preset, overrides, stage=stage, base=base)
    if cfg.env.task != stage_task(stage):
        raise MelaError(f"env.task: must be '{stage_task(stage)}' for {stage}")
    return cfg


def continued_env(init: str | Path) -> dict[str, Any]:
    """The env a gated policy ``init`` (run folder, policy file or shipped name) was trained in,
    from its file's resolved config, with ``goal_obs_max_m`` set to the goal cap its
    observation layout records (``ship amend --goal-obs-max`` sets that after training)."""
    from melacli.checkpoint import load_policy
    from melacli.env.config import upgrade_env_dict
    from melacli.interface import policy_goal_obs_max

    try:
        _, blob = load_policy(init)
    except MelaError as e:
        raise MelaError(f"--init: {e}") from None
    arch = (blob.get("actor_spec") or {}).get("arch")
    if arch not in ("mela", "moe"):
        raise MelaError(
            f"--init: {init} holds a '{arch}' policy, not a gated one; continue a co-trained "
            "(mela or moe) policy, or start from the stage-1 experts without --init"
        )
    env = (blob.get("config") or {}).get("env")
    if not isinstance(env, dict):
        raise MelaError(
            f"init: {init} records no training env to continue in; "
            "set init_env=defaults to start from the stage defaults"
        )
    env = upgrade_env_dict(env)
    env["goal_obs_max_m"] = policy_goal_obs_max(blob)
    return env
