"""The SAC training loop shared by stage 1 (``mela pretrain``) and stage 2 (``mela cotrain``).

The runner owns the loop, the run folder and the checkpoints; the CLI owns the terminal and gets
progress through a callback. Interrupts (Ctrl-C, SIGTERM) stop at the next step boundary, write a
checkpoint and the current policy, and return normally, so ``--resume RUN`` continues exactly.

Faults: whatever ends :meth:`Trainer.run` (an error, an interrupt, the end), the learner thread,
the metrics file and the env workers are closed in one place (:meth:`Trainer.close`), so the
process always exits. A non-finite loss stops the run with :class:`Diverged` before anything is
saved: the last checkpoint stays the last good state.
"""

from __future__ import annotations

import copy
import math
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch

from melacli.checkpoint import CHECKPOINT_FORMAT, atomic_torch_save, atomic_write_json, save_policy
from melacli.env.control import ActionMap
from melacli.env.procvec import ProcVectorEnv
from melacli.env.randomize import DRAW_NAMES
from melacli.env.vector import VectorEnv
from melacli.errors import MelaError
from melacli.interface import make_meta
from melacli.train.augment import Mirror
from melacli.train.metrics import MetricsWriter, plot_learning_curve
from melacli.train.monitor import evaluate, gate_stats, log_draws
from melacli.train.replay import ReplayBuffer
from melacli.train.runconfig import CotrainConfig, PretrainConfig
from melacli.train.runtime import (
    Diverged,
    TrainResult,
    check_replay_memory,
    peak_rss_mb,
    stop_on_signals,
)
from melacli.train.sac import SAC

Reporter = Callable[[dict[str, Any]], None]
UpdateJob = Future[list[dict[str, float]]] | list[dict[str, float]]
"""SAC updates running in the learner thread, or their metrics when they ran in place."""

SAC_METRICS = (
    "loss/critic",
    "loss/actor",
    "loss/smoothing",
    "loss/alpha",
    "alpha",
    "entropy",
    "q/mean",
)


class Trainer:
    """Collect samples from a :class:`VectorEnv`, update SAC, log, evaluate, checkpoint."""

    def __init__(
        self,
        cfg: PretrainConfig | CotrainConfig,
        actor: torch.nn.Module,
        run_dir: Path,
        kind: str,
        stage: str,
        device: str | None = None,
        extra_meta: dict[str, Any] | None = None,
    ) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.kind = kind
        self.stage = stage
        t = cfg.train
        torch.set_num_threads(t.torch_threads)
        self.task = cfg.env.task
        check_replay_memory(min(cfg.sac.buffer_size, t.total_samples))
        self._learner: ThreadPoolExecutor | None = None
        self._writer: MetricsWriter | None = None
        self.venv: VectorEnv | ProcVectorEnv = (
            ProcVectorEnv(
                self.task,
                t.n_envs,
                cfg.env,
                t.env_processes,
                t.seed,
                path=t.env_path,
                ipc=t.env_ipc,
            )
            if t.env_processes > 0
            else VectorEnv(self.task, t.n_envs, cfg.env, t.n_threads, t.seed, path=t.env_path)
        )
        try:
            self._build(cfg, actor, kind, stage, device, extra_meta)
        except BaseException:
            self.close()
            raise

    def _build(
        self,
        cfg: PretrainConfig | CotrainConfig,
        actor: torch.nn.Module,
        kind: str,
        stage: str,
        device: str | None,
        extra_meta: dict[str, Any] | None,
    ) -> None:
        """Everything after the envs: learner, replay, bookkeeping (see ``__init__``)."""
        t = cfg.train
        amap = ActionMap.from_config(cfg.env.action)
        self.sac = SAC(
            cfg.sac, actor, device=device, seed=t.seed, action_low=amap.low, action_high=amap.high
        )
        self.actor = self.sac.actor
        try:
            self.replay = ReplayBuffer(
                min(cfg.sac.buffer_size, t.total_samples), device=self.sac.device, seed=t.seed + 1
            )
        except MemoryError:
            raise MelaError(
                f"sac.buffer_size: not enough memory for a replay buffer of "
                f"{min(cfg.sac.buffer_size, t.total_samples)} transitions; lower it"
            ) from None
        self.mirror = Mirror(cfg.sac.mirror, self.sac.device) if cfg.sac.mirror > 0 else None
        self.rng = np.random.default_rng(t.seed + 2)
        self.samples = 0
        self.wall_s = 0.0
        self.config_dict = cfg.model_dump(mode="json")
        self.meta = make_meta(kind, stage, self.config_dict, actor.spec) | (extra_meta or {})
        self.meta["precision"] = "bf16-autocast" if self.sac.bf16 else "fp32"
        self.last_eval: dict[str, float] = {}
        self.columns = self._columns()
        # acting uses a copy of the actor, so the learner can update in its own thread while the
        # envs step (the same order of operations either way: results do not depend on it)
        self.acting = copy.deepcopy(self.actor).requires_grad_(False)
        self._acting_params = list(self.acting.parameters()) + list(self.acting.buffers())
        self._learner_params = list(self.actor.parameters()) + list(self.actor.buffers())
        self._learner = (
            ThreadPoolExecutor(1, thread_name_prefix="mela-learner") if t.overlap else None
        )
        self.pending = 0
        self._saved_at = -1
        # an interrupt between a step's hand-over and the next leaves the acting copy one update
        # job behind the learner (as at every step): the checkpoint keeps both, see run()
        self._inflight: list[dict[str, float]] | None = None
        self._resume_job: list[dict[str, float]] | None = None

    def _sac_metrics(self) -> tuple[str, ...]:
        """The SAC update's logged metrics: :data:`SAC_METRICS`, and the gate prior's loss
        when ``sac.gate_prior`` is on."""
        return SAC_METRICS + (("loss/gate_prior",) if self.cfg.sac.gate_prior > 0 else ())

    def _columns(self) -> list[str]:
        cols = ["samples", "wall_s", "samples_per_s", "peak_rss_mb", "updates", "episodes"]
        cols += ["train/return"]
        cols += ["train/length", "train/step_reward"]
        cols += [f"reward/{k}" for k in self.venv.reward_names]
        cols += list(self._sac_metrics())
        cols += [
            "eval/return",
            "eval/step_reward",
            "eval/success",
            "eval/length",
            "eval/stand_time",
        ]
        if getattr(self.actor, "spec", {}).get("arch", "expert") != "expert":
            n = self.actor.spec["n_experts"]
            cols += [f"gate/w{i}" for i in range(n)]
            cols += ["gate/entropy", "gate/entropy_max", "gate/top_share"]
        return cols

    # --- state -------------------------------------------------------------------------------
    def state_dict(self, obs: np.ndarray) -> dict[str, Any]:
        v = self.venv
        return {
            "format": CHECKPOINT_FORMAT,
            "samples": self.samples,
            "wall_s": self.wall_s,
            "sac": self.sac.state_dict(),
            "replay": self.replay.state_dict(copy=False),
            "rng": self.rng.bit_generator.state,
            "venv": v.get_state(),
            "last_eval": self.last_eval,
            "pending_updates": self.pending,
            "torch_rng": torch.get_rng_state(),
            "acting": None
            if self._inflight is None
            else {k: v.detach().clone() for k, v in self.acting.state_dict().items()},
            "inflight_metrics": self._inflight,
        }

    def load_state_dict(self, s: dict[str, Any]) -> np.ndarray:
        self.samples = int(s["samples"])
        self.wall_s = float(s["wall_s"])
        self.sac.load_state_dict(s["sac"])
        self._load_replay(s["replay"])
        self.rng.bit_generator.state = s["rng"]
        obs = self.venv.set_state(s["venv"])
        self.pending = int(s.get("pending_updates", 0))
        with torch.no_grad():
            torch._foreach_copy_(self._acting_params, self._learner_params)
        if s.get("acting") is not None:  # interrupted mid-step: the acting copy lags one job
            self.acting.load_state_dict(s["acting"])
            self._resume_job = [dict(m) for m in s.get("inflight_metrics") or [{}]]
        self.last_eval = dict(s.get("last_eval", {}))
        torch.set_rng_state(s["torch_rng"])
        return obs

    def carry(self, state: dict[str, Any], parts: list[str]) -> dict[str, Any]:
        """Start from ``parts`` of another run's checkpoint (:meth:`state_dict` output):
        critics and temperature go to the learner (:meth:`SAC.carry`), replay fills the empty
        buffer with that run's transitions. Returns what was carried, for the run's meta."""
        self.sac.carry(state["sac"], parts)
        out: dict[str, Any] = {"parts": list(parts), "from_samples": int(state["samples"])}
        if "temperature" in parts:
            out["alpha"] = float(self.sac.alpha)
        if "replay" in parts:
            out["replay_transitions"] = self.replay.extend_from_state(state["replay"])
        return out

    def _load_replay(self, rep: dict[str, Any]) -> None:
        """Restore the replay buffer, also when ``train.total_samples`` changed since the
        checkpoint (the capacity is ``min(buffer_size, total_samples)``): a buffer that never
        wrapped moves into the new capacity exactly; otherwise the stored capacity is kept."""
        cap = int(rep["capacity"])
        if cap != self.replay.capacity:
            size = int(rep["size"])
            if self.samples <= cap and size <= self.replay.capacity:
                rep = {**rep, "capacity": self.replay.capacity, "ptr": size % self.replay.capacity}
            else:
                self.replay = ReplayBuffer(
                    cap, device=self.sac.device, seed=self.cfg.train.seed + 1
                )
        self.replay.load_state_dict(rep)

    def save(self, obs: np.ndarray) -> None:
        """Checkpoint (resume state) and the current policy, both atomically."""
        if self._saved_at == self.samples:
            return  # already saved at this sample count (e.g. a checkpoint at the last step)
        self._saved_at = self.samples
        for name, p in self.actor.state_dict().items():
            if p.is_floating_point() and not bool(p.isfinite().all()):
                raise Diverged(
                    f"training diverged: actor weight {name} is not finite at {self.samples} "
                    f"samples; not saved ({self._last_good()}); lower sac.lr or check the config"
                )
        atomic_torch_save(self.run_dir / "checkpoint.pt", self.state_dict(obs))
        save_policy(self.run_dir / "policy.pt", self.actor, self.meta, self.config_dict)

    def snapshot(self) -> Path:
        """Keep the current policy as ``snapshots/policy-<samples>.pt`` (``train.snapshot_every``):
        a self-contained policy file like ``policy.pt``, its meta giving the sample count."""
        path = self.run_dir / "snapshots" / f"policy-{self.samples}.pt"
        path.parent.mkdir(exist_ok=True)
        save_policy(path, self.actor, self.meta | {"samples": self.samples}, self.config_dict)
        return path

    # --- learner thread ------------------------------------------------------------------------
    def _sample_batches(self, k: int) -> list[dict[str, torch.Tensor]]:
        """The batches of the next ``k`` updates, drawn now (on the calling thread): the learner
        never reads the replay, so transitions can be added while it runs."""
        bs = self.cfg.sac.batch_size
        batches = [self.replay.sample(bs) for _ in range(k)]
        if self.mirror is not None:
            batches = [self.mirror(b, self.replay.rng) for b in batches]
        return batches

    def _updates(self, batches: list[dict[str, torch.Tensor]]) -> list[dict[str, float]]:
        """One SAC update per batch; a non-finite loss raises :class:`Diverged`."""
        out = []
        for batch in batches:
            m = self.sac.update(batch)
            bad = [k for k, v in m.items() if not math.isfinite(v)]
            if bad:
                raise Diverged(
                    f"training diverged: {bad[0]} = {m[bad[0]]} at update {self.sac.n_updates} "
                    f"(about {self.samples} samples); stopped without saving "
                    f"({self._last_good()}); lower sac.lr or check the reward and config"
                )
            out.append(m)
        return out

    def _last_good(self) -> str:
        if self._saved_at < 0:
            return "no checkpoint had been saved yet"
        ckpt = self.run_dir / "checkpoint.pt"
        return f"{ckpt} at {self._saved_at} samples is the last good state"

    def _start_updates(self, batches: list[dict[str, torch.Tensor]]) -> UpdateJob:
        """Run the updates in the learner thread (``train.overlap``) or right away."""
        if not batches:
            return []
        if self._learner is None:
            return self._updates(batches)
        return self._learner.submit(self._updates, batches)

    def _finish_updates(self, job: UpdateJob) -> list[dict[str, float]]:
        """Wait for the updates and copy the new actor weights into the acting copy."""
        out = job.result() if isinstance(job, Future) else job
        if out:
            self._sync_acting()
        return out

    def _sync_acting(self) -> None:
        """Acting copy <- learner's actor (weights and buffers)."""
        with torch.no_grad():
            torch._foreach_copy_(self._acting_params, self._learner_params)

    def _hand_over(
        self, job: UpdateJob, batches: list[dict[str, torch.Tensor]]
    ) -> tuple[list[dict[str, float]], UpdateJob | None]:
        """Finish ``job`` and start the updates of ``batches``: (job's metrics, the new job).

        When both run in the learner thread, the new updates are queued *before* waiting, so the
        learner goes straight on instead of idling until this thread wakes up (~0.6 ms a step
        measured here): it first copies the finished job's weights into the acting copy (what
        :meth:`_finish_updates` does on this thread), then runs the new updates. This thread
        returns once that copy is made, so it acts with the same weights as before and every
        number stays the same.
        """
        if self._learner is None or not isinstance(job, Future) or not batches:
            out = self._finish_updates(job)
            return out, (self._start_updates(batches) if batches else None)
        copied = threading.Event()
        previous = job
        errors: list[BaseException] = []

        def copy_then_update() -> list[dict[str, float]]:
            try:
                previous.result()  # done (one learner thread runs jobs in order); re-raises
                self._sync_acting()  # a Future always holds at least one update
            except BaseException as e:
                errors.append(e)
                raise
            finally:
                copied.set()
            return self._updates(batches)

        following = self._learner.submit(copy_then_update)
        out = previous.result()
        copied.wait()
        if errors:
            raise errors[0]  # the copy failed in the learner thread: raise it here, now
        return out, following

    # --- loop ----------------------------------------------------------------------------------
    def close(self) -> None:
        """The one shutdown path: learner thread, metrics file, env workers (idempotent)."""
        if self._learner is not None:
            self._learner.shutdown(wait=True, cancel_futures=True)
            self._learner = None
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        self.venv.close()

    def run(
        self, resume: dict[str, Any] | None = None, report: Reporter | None = None
    ) -> TrainResult:
        """Train to ``train.total_samples`` (or until interrupted); always closes, see
        :meth:`close`."""
        try:
            return self._run(resume, report)
        finally:
            self.close()

    def _run(self, resume: dict[str, Any] | None, report: Reporter | None) -> TrainResult:
        cfg, t = self.cfg, self.cfg.train
        atomic_write_json(self.run_dir / "config.json", self.config_dict)
        atomic_write_json(self.run_dir / "meta.json", self.meta)
        writer = MetricsWriter(
            self.run_dir,
            self.columns,
            resume=resume is not None,
            upto=None if resume is None else int(resume["samples"]),
        )
        self._writer = writer
        draw_log = (
            MetricsWriter(
                self.run_dir,
                ["samples", "env", *DRAW_NAMES],
                resume=resume is not None,
                upto=None if resume is None else int(resume["samples"]),
                name="randomization.csv",
                tensorboard=False,
            )
            if cfg.env.randomize.enabled
            else None
        )
        job: UpdateJob | None = None
        if resume is not None:
            obs = self.load_state_dict(resume)
            job = self._resume_job  # a job done before the interrupt, its weights not yet acted on
        else:
            obs, info0 = self.venv.reset()
            if draw_log is not None:
                log_draws(draw_log, 0, info0)
        n = t.n_envs
        acc: dict[str, list[float]] = {}
        ep_returns: list[float] = []
        ep_lengths: list[float] = []
        step_rewards: list[float] = []
        next_log = (self.samples // t.log_every + 1) * t.log_every
        next_eval = (self.samples // t.eval_every + 1) * t.eval_every
        next_ckpt = (self.samples // t.checkpoint_every + 1) * t.checkpoint_every
        snap_every = t.snapshot_every or t.total_samples + 1  # 0: never due
        next_snap = (self.samples // snap_every + 1) * snap_every
        start = time.perf_counter() - self.wall_s
        interval_t0, interval_s0 = time.perf_counter(), self.samples
        interrupted = False
        with stop_on_signals() as flag:
            while self.samples < t.total_samples:
                if flag["stop"]:
                    interrupted = True
                    break
                if job is None:  # first step, or the step after an evaluation/log/checkpoint
                    job = self._start_updates(self._sample_batches(self.pending))
                    self.pending = 0
                # the learner runs the updates owed so far while this step is chosen and stepped
                if self.samples < cfg.sac.warmup and cfg.sac.warmup_actions == "uniform":
                    actions = self.rng.uniform(-1.0, 1.0, (n, 12)).astype(np.float32)
                else:
                    actions = self.sac.act(obs, actor=self.acting)
                next_obs, reward, term, trunc, info = self.venv.step(actions)
                # the learner works on batches drawn earlier: the replay may change meanwhile
                self.replay.add_batch(obs, actions, reward, info["final_obs"], term)
                obs = next_obs
                self.samples += n
                if draw_log is not None:
                    log_draws(draw_log, self.samples, info)
                ready = self.samples >= cfg.sac.warmup and len(self.replay) >= cfg.sac.batch_size
                self.pending = self.sac.num_updates_for(n) if ready else 0
                last = self.samples >= t.total_samples
                # unless an evaluation, log or checkpoint is due, draw the next batches now,
                # while the learner runs; when one is due, the draws wait for the top of the next
                # step (a checkpoint stores the replay's RNG as it is before them)
                batches = (
                    self._sample_batches(self.pending)
                    if last or self.samples < min(next_eval, next_log, next_ckpt, next_snap)
                    else None
                )
                finished, job = self._hand_over(job, batches or [])
                for m in finished:
                    for k in self._sac_metrics():
                        if k in m:
                            acc.setdefault(k, []).append(m[k])
                if batches is not None:
                    self.pending = 0
                    if last and job is not None:
                        self._finish_updates(job)
                        job = None
                step_rewards.extend(reward.tolist())
                for k, v in info["reward_terms"].items():
                    acc.setdefault(f"reward/{k}", []).append(float(v.mean()))
                done = info["done"]
                if done.any():
                    ep_returns.extend(info["episode_return"][done].tolist())
                    ep_lengths.extend(info["episode_length"][done].tolist())
                if self.samples >= next_eval or self.samples >= t.total_samples:
                    self.last_eval = evaluate(self.actor, self.task, cfg.env, t.eval_episodes)
                    next_eval += t.eval_every
                    evaluated = True
                else:
                    evaluated = False
                if self.samples >= next_log or evaluated:
                    now = time.perf_counter()
                    self.wall_s = now - start
                    row: dict[str, Any] = {
                        "samples": self.samples,
                        "wall_s": self.wall_s,
                        "samples_per_s": (self.samples - interval_s0)
                        / max(now - interval_t0, 1e-9),
                        "peak_rss_mb": peak_rss_mb(),
                        "updates": self.sac.n_updates,
                        "episodes": len(ep_returns),
                        "train/return": float(np.mean(ep_returns)) if ep_returns else None,
                        "train/length": float(np.mean(ep_lengths)) if ep_lengths else None,
                        "train/step_reward": float(np.mean(step_rewards)) if step_rewards else None,
                        **{k: float(np.mean(v)) for k, v in acc.items()},
                    }
                    if evaluated:
                        row |= self.last_eval
                    if "gate/entropy" in self.columns and len(self.replay):
                        # the most recent transitions: no draw from the replay's RNG
                        k = min(2048, len(self.replay))
                        idx = (self.replay.ptr - 1 - np.arange(k)) % len(self.replay)
                        row |= gate_stats(self.actor, self.replay.data["obs"][idx])
                    writer.write(row)
                    if report is not None:
                        report(row | {"total": t.total_samples, "last_eval": self.last_eval})
                    acc, ep_returns, ep_lengths, step_rewards = {}, [], [], []
                    interval_t0, interval_s0 = now, self.samples
                    while next_log <= self.samples:
                        next_log += t.log_every
                if self.samples >= next_ckpt:
                    self.wall_s = time.perf_counter() - start
                    self.save(obs)
                    plot_learning_curve(self.run_dir, self._title(), t.epoch_samples)
                    next_ckpt += t.checkpoint_every
                if self.samples >= next_snap:
                    self.snapshot()
                    while next_snap <= self.samples:
                        next_snap += snap_every
            if job is not None:
                # stopped while the learner ran: let it finish, but keep the acting copy as it
                # is (one job behind, as at every step) and save both, so that the resumed run
                # acts and hands over exactly as this one would have
                self._inflight = job.result() if isinstance(job, Future) else job
            self.wall_s = time.perf_counter() - start
            self.save(obs)
        plot_learning_curve(self.run_dir, self._title(), t.epoch_samples)
        return TrainResult(self.run_dir, self.samples, interrupted, self.wall_s, self.last_eval)

    def _title(self) -> str:
        arch = self.actor.spec.get("arch", "expert")
        return f"{self.stage} ({arch}), {self.run_dir.name}"
