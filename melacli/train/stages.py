"""Stage 1 (``mela pretrain``) and stage 2 (``mela cotrain``) runners: build the actor, the run
folder and the :class:`~melacli.train.trainer.Trainer`."""

from __future__ import annotations

import contextvars
import functools
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from melacli.checkpoint import (
    RunLock,
    load_checkpoint,
    load_policy,
    new_run_dir,
    read_json,
    resolve_policy_file,
)
from melacli.env import layout
from melacli.env.config import upgrade_env_dict
from melacli.errors import MelaError
from melacli.interface import policy_trot_goal
from melacli.nets import build_actor
from melacli.policies import file_sha256, is_shipped_file
from melacli.train.runconfig import CotrainConfig, PretrainConfig
from melacli.train.runtime import TrainResult
from melacli.train.sac import make_actor
from melacli.train.trainer import Reporter, Trainer

F = TypeVar("F", bound=Callable[..., Any])
_HELD: contextvars.ContextVar[list[tuple[Path, bool | None, RunLock]]] = contextvars.ContextVar(
    "mela_run_folders"
)
"""The run folders the running runner locked: (folder, made by it (None: resumed), lock)."""


def owns_run_folder(fn: F) -> F:
    """A runner that makes or resumes a run folder holds its :class:`RunLock` until it returns;
    when it fails or is interrupted before its first checkpoint, a folder it made is removed
    (nothing in it can be resumed)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        token = _HELD.set([])
        try:
            return fn(*args, **kwargs)
        except BaseException:
            for folder, made, _ in _HELD.get():
                if made is not None and not (folder / "checkpoint.pt").exists():
                    _discard(folder, made)
            raise
        finally:
            for _, _, lock in _HELD.get():
                lock.release()
            _HELD.reset(token)

    return wrapper  # type: ignore[return-value]


def _discard(folder: Path, made: bool) -> None:
    """Remove a run folder this process made (or emptied an existing empty one it filled)."""
    if made:
        shutil.rmtree(folder, ignore_errors=True)
        return
    for p in folder.iterdir():
        if p.name == ".lock":
            continue
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)


def _hold(folder: Path, made: bool | None, what: str) -> None:
    lock = RunLock(folder).acquire(what)
    _HELD.get().append((folder, made, lock))


def expert_actor(cfg: PretrainConfig | CotrainConfig, seed: int) -> Any:
    """A fresh stage-1 expert actor of ``cfg.sac``'s sizes, bounds and inputs (seeded)."""
    return make_actor(cfg.sac, "expert", seed=seed)


@owns_run_folder
def pretrain(
    stage: str,
    cfg: PretrainConfig,
    runs_root: Path,
    out: Path | None = None,
    device: str | None = None,
    report: Reporter | None = None,
) -> TrainResult:
    """Train one expert from scratch in a new run folder."""
    run_dir = _make_dir(out, runs_root, stage)
    actor = expert_actor(cfg, cfg.train.seed)
    extra: dict[str, Any] = {}
    if cfg.imitation.samples > 0:
        if stage != "trotting":
            raise MelaError(
                "imitation.samples: the reference fit is for the trotting expert; "
                "set it to 0 for this stage"
            )
        import torch

        from melacli.train.imitation import fit_actor

        torch.set_num_threads(cfg.train.torch_threads)
        extra["imitation"] = fit_actor(actor, cfg.imitation, cfg.env, cfg.train.seed)
    trainer = Trainer(cfg, actor, run_dir, "pretrain", stage, device=device, extra_meta=extra)
    return trainer.run(report=report)


def check_action_map(name: str, path: Path, blob: dict[str, Any], cfg: CotrainConfig) -> None:
    """Blending experts' parameters only makes sense when their actions mean the same joint
    references as the co-training env's, and their velocity input the same frame (for experts
    that observe it): raise a one-line error when they do not."""
    import numpy as np

    from melacli.env.control import ActionMap
    from melacli.env.tasks import TASKS
    from melacli.interface import policy_action_map, policy_lin_vel_frame

    mine, theirs = ActionMap.from_config(cfg.env.action), policy_action_map(blob)
    if not (np.allclose(mine.low, theirs.low) and np.allclose(mine.high, theirs.high)):
        raise MelaError(
            f"env.action: --{name} {path} was trained with the '{theirs.mapping}' action mapping "
            f"but this co-training uses '{mine.mapping}'; set env.action to the experts' "
            "mapping or give experts trained with this one"
        )
    frame = policy_lin_vel_frame(blob)
    task = TASKS.get(str((blob.get("meta") or {}).get("task")), TASKS["target-following"])
    if "lin_vel" in task.obs_fields and frame != cfg.env.lin_vel_frame:
        raise MelaError(
            f"env.lin_vel_frame: --{name} {path} observed its velocity in the '{frame}' frame "
            f"but this co-training uses '{cfg.env.lin_vel_frame}'; set "
            f"env.lin_vel_frame={frame} or give experts trained with this one"
        )


def _new_actor(cfg: CotrainConfig) -> Any:
    """A fresh stage-2 actor of ``cfg``'s architecture, sizes and exploration bounds (seeded)."""
    return make_actor(cfg.sac, cfg.architecture, cfg.experts, cfg.train.seed)


def cotrain_actor(
    cfg: CotrainConfig, fall_recovery: Path, trotting: Path
) -> tuple[Any, dict[str, Any]]:
    """The stage-2 actor: experts 0..N/2-1 copied from the fall-recovery expert, N/2..N-1 from
    the trotting expert (Fig. 6B); the gate as ``cfg.gate_init`` says (random: the paper's, see
    :mod:`melacli.train.gate_init`)."""
    if cfg.experts % 2:
        raise MelaError(f"experts: {cfg.experts} must be even (half from each stage-1 expert)")
    sources, recorded = {}, {}
    for name, path in (("fall-recovery", fall_recovery), ("trotting", trotting)):
        try:
            file = resolve_policy_file(path)
            actor, blob = load_policy(file, expect_arch="expert")
        except MelaError as e:
            raise MelaError(f"--{name}: {e}") from None
        key = name.replace("-", "_")
        # a shipped expert by its name, which any install resolves; a folder or file by path
        recorded[key] = str(path) if is_shipped_file(file) else str(Path(path).resolve())
        recorded[f"{key}_sha256"] = file_sha256(file)
        stage = blob["meta"].get("stage")
        if stage != name:
            raise MelaError(f"--{name}: {path} holds a '{stage}' expert, expected '{name}'")
        sources[name] = (actor, blob)
        check_action_map(name, path, blob, cfg)
    s = cfg.sac
    exp = sources["fall-recovery"][0].spec["expert_hidden"]
    if list(exp) != list(s.actor_hidden) or list(
        sources["trotting"][0].spec["expert_hidden"]
    ) != list(s.actor_hidden):
        raise MelaError(
            f"sac.actor_hidden: {list(s.actor_hidden)} differs from the stage-1 experts' {exp}"
        )
    actor = _new_actor(cfg)
    half = cfg.experts // 2
    for n in range(cfg.experts):
        src, blob = sources["fall-recovery" if n < half else "trotting"]
        # a trotting expert that saw a goal ahead acts, without the goal, as if on course
        actor.load_expert(
            n, src.net, src.expert_in.indices, layout.goal_ahead(policy_trot_goal(blob))
        )
    import torch

    from melacli.train.gate_init import initialise

    torch.set_num_threads(cfg.train.torch_threads)
    fit = initialise(
        actor,
        cfg.gate_init,
        cfg.env,
        sources["fall-recovery"][0],
        sources["trotting"][0],
        cfg.train.seed,
        policy_trot_goal(sources["trotting"][1]),
    )
    meta = {
        "init": {
            **recorded,
            "experts_from_fall_recovery": list(range(half)),
            "experts_from_trotting": list(range(half, cfg.experts)),
            "gate": cfg.gate_init.mode,
            **fit,
        }
    }
    return actor, meta


def continued_actor(cfg: CotrainConfig, init: Path) -> tuple[Any, dict[str, Any]]:
    """The stage-2 actor continued from the gated policy ``init`` (a run folder, a policy file
    or a shipped name such as ``mela``): its experts and gate as they are (no gate fit), the
    exploration bounds of ``cfg.sac``. Its architecture, expert count, layer sizes and action
    mapping must be this config's."""
    try:
        src, blob = load_policy(init)
    except MelaError as e:
        raise MelaError(f"--init: {e}") from None
    spec = dict(blob["actor_spec"])
    s = cfg.sac
    want = {
        "arch": cfg.architecture,
        "n_experts": cfg.experts,
        "expert_hidden": list(s.actor_hidden),
        "gate_hidden": list(s.gate_hidden),
    }
    for key, value in want.items():
        if spec.get(key) != value:
            raise MelaError(
                f"--init: {init} has {key} {spec.get(key)!r} but this co-training uses "
                f"{value!r}; continue a policy of the same shape"
            )
    for key, name in (("expert_index", "expert_obs"), ("gate_index", "gate_obs")):
        theirs = list(spec.get(key, []))
        if theirs != getattr(s, key):
            raise MelaError(
                f"sac.{name}: --init {init} reads {layout.fields_of(theirs)} but this "
                f"co-training sets {list(getattr(s, name))}; set sac.{name} to the policy's"
            )
    check_action_map("init", init, blob, cfg)
    actor = _new_actor(cfg)
    actor.load_state_dict(src.state_dict())
    meta = {
        "init": {
            "continued_from": str(resolve_policy_file(init).resolve()),
            "continued_from_meta": {
                k: (blob.get("meta") or {}).get(k)
                for k in ("stage", "mela_version", "created", "init")
            },
            "gate": "continued",
        }
    }
    return actor, meta


@owns_run_folder
def cotrain(
    cfg: CotrainConfig,
    fall_recovery: Path,
    trotting: Path,
    runs_root: Path,
    out: Path | None = None,
    device: str | None = None,
    report: Reporter | None = None,
    init: Path | None = None,
) -> TrainResult:
    """Stage 2 on target following in a new run folder: from the stage-1 experts, or
    continuing the gated policy ``init``."""
    init = init if init is not None else (Path(cfg.init) if cfg.init else None)
    if init is not None:
        actor, meta = continued_actor(cfg, init)
    else:
        actor, meta = cotrain_actor(cfg, fall_recovery, trotting)
    carried = _carried_state(cfg, init)
    run_dir = _make_dir(out, runs_root, f"cotrain-{cfg.architecture}")
    trainer = Trainer(cfg, actor, run_dir, "cotrain", "cotrain", device=device, extra_meta=meta)
    if carried is not None:
        try:
            trainer.meta["init"]["carried"] = trainer.carry(carried, list(cfg.init_carry))
        except (RuntimeError, ValueError, KeyError) as e:
            trainer.close()
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise MelaError(
                f"init_carry: {init}'s learner state does not fit this co-training ({first}); "
                f"use the same sac.critic_hidden or drop init_carry"
            ) from None
    return trainer.run(report=report)


def _carried_state(cfg: CotrainConfig, init: Path | None) -> dict[str, Any] | None:
    """The checkpoint whose learner state ``cfg.init_carry`` carries over, or None."""
    if not cfg.init_carry:
        return None
    if init is None:
        raise MelaError(
            "init_carry: carries a run's learner state but no --init run is given; "
            "pass --init RUN (a run folder) or drop init_carry"
        )
    if not (Path(init) / "checkpoint.pt").is_file():
        raise MelaError(
            f"init_carry: {init} is not a run folder with a checkpoint.pt; give --init the run "
            f"folder (not a policy file or a shipped name) or drop init_carry"
        )
    state = load_checkpoint(Path(init), "init_carry")
    meta = read_json(Path(init) / "meta.json") if (Path(init) / "meta.json").exists() else {}
    if meta.get("kind") != "cotrain":
        raise MelaError(
            f"init_carry: {init} is a '{meta.get('kind')}' run; its critics see another task, "
            f"carry a co-training run's state or drop init_carry"
        )
    return state


@owns_run_folder
def resume(
    run: Path,
    device: str | None = None,
    report: Reporter | None = None,
    expect_stage: str | None = None,
) -> TrainResult:
    """Continue an interrupted run exactly from its checkpoint."""
    run = Path(run)
    meta = read_json(run / "meta.json") if (run / "meta.json").exists() else None
    if meta is None:
        raise MelaError(f"--resume: {run} has no meta.json; is it a mela run folder?")
    if expect_stage is not None and meta.get("stage") != expect_stage:
        raise MelaError(
            f"--resume: {run} is a '{meta.get('stage')}' run, not '{expect_stage}'; "
            f"resume it with the command of its stage"
        )
    _hold(run, None, "--resume")
    state = load_checkpoint(run)
    data = read_json(run / "config.json")
    if isinstance(data, dict) and isinstance(data.get("env"), dict):
        data["env"] = upgrade_env_dict(data["env"])
    from pydantic import ValidationError

    from melacli.config import format_validation_error

    model = CotrainConfig if meta["kind"] == "cotrain" else PretrainConfig
    try:
        cfg = model.model_validate(data)
    except ValidationError as e:
        raise MelaError(format_validation_error(e)) from None
    spec = dict(meta["actor"])
    actor = build_actor(**spec)
    extra = {k: meta[k] for k in ("init", "created") if k in meta}
    trainer = Trainer(cfg, actor, run, meta["kind"], meta["stage"], device=device, extra_meta=extra)
    return trainer.run(resume=state, report=report)


def _make_dir(out: Path | None, root: Path, stage: str) -> Path:
    """The new run folder, made, checked writable and locked (see :func:`owns_run_folder`)."""
    what = "--out" if out is not None else "--runs"
    try:
        if out is None:
            folder, made = new_run_dir(root, stage), True
        else:
            folder = Path(out)
            made = not folder.exists()
            if folder.exists() and not folder.is_dir():
                raise MelaError(f"--out: {folder} is a file; give a folder for the new run")
            if not made and any(folder.iterdir()):
                if (folder / ".lock").exists():
                    RunLock(folder).acquire("--out").release()  # in use: says so
                raise MelaError(
                    f"--out: {folder} exists and is not empty; choose a new folder or --resume it"
                )
            folder.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        where = out if out is not None else root
        raise MelaError(f"{what}: cannot make a run folder in {where} ({e.strerror})") from None
    _hold(folder, made, what)
    return folder
