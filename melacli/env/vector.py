"""A batch of :class:`LocomotionEnv` stepped together, with autoreset inside the same step.

Built for a replay-buffer learner: ``step`` returns, beside the usual arrays,
``infos["final_obs"]``, the observation each env's action led to (before any reset), so the
transition ``(obs, action, reward, infos["final_obs"], terminated)`` is right for every row.
Rows that ended (terminated or truncated) are reset at once and their new first observation is
in the returned ``obs``: there is no "reset step" with reward 0 as in gymnasium's default
next-step autoreset.

Two paths compute a step (``path``):

- ``"batch"`` (default): :class:`melacli.env.batch.BatchStepper`. Per env only ``ctrl``,
  ``mj_step`` and a copy of a few MjData fields into stacked arrays run (in the worker thread
  that owns the env's chunk; ``mj_step`` releases the GIL); the action map and filter before,
  and the observation, every reward term, the terminations and the episode bookkeeping after,
  are numpy over the whole batch (``mela bench env`` measures both paths).
- ``"reference"``: every env's whole ``LocomotionEnv.step`` in its chunk's worker, the
  reference that ``tests/test_batch.py`` holds the batch path to (1e-9).

Resets (autoresets included) run ``LocomotionEnv.reset`` per env on either path. Because each
env's physics runs on its own ``MjData`` and RNG, results do not depend on ``n_threads``.

Seeding: env ``i`` is seeded with ``seed + i`` at the first reset; later resets (autoresets
included) draw from that env's own generator.
"""

from __future__ import annotations

from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Literal, Self

import gymnasium as gym
import mujoco
import numpy as np

from melacli.env import layout
from melacli.env.batch import BatchStepper
from melacli.env.config import EnvConfig
from melacli.env.locomotion import LocomotionEnv, load_model, make_config
from melacli.errors import MelaError

EnvPath = Literal["batch", "reference"]
ENV_PATHS: tuple[str, ...] = ("batch", "reference")


def _draws(reset_info: dict[str, Any]) -> list[float] | None:
    """The randomisation draws of a reset (``melacli.env.randomize.DRAW_NAMES``), if any."""
    d = reset_info.get("randomization")
    return None if d is None else [float(x) for x in d]


class BatchEnv:
    """What :class:`VectorEnv` and :class:`melacli.env.procvec.ProcVectorEnv` share: the
    argument checks of ``step``/``get_state``/``set_state`` and the context-manager protocol."""

    num_envs: int
    _seeded: bool

    def close(self) -> None:
        raise NotImplementedError

    def _require_reset(self, what: str) -> None:
        if not self._seeded:
            raise MelaError(f"VectorEnv: call reset() before {what}()")

    def _check_actions(self, actions: np.ndarray) -> np.ndarray:
        """``actions`` as an array of shape (n, 12), or a MelaError naming the shape."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs, layout.ACT_DIM):
            raise MelaError(
                f"actions: shape {actions.shape}, expected ({self.num_envs}, {layout.ACT_DIM})"
            )
        return actions

    def _check_snapshot(self, state: dict[str, Any]) -> None:
        if len(state["envs"]) != self.num_envs:
            raise MelaError(
                f"VectorEnv state: {len(state['envs'])} envs, this batch has {self.num_envs}"
            )

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return self.num_envs


class VectorEnv(BatchEnv):
    """``n_envs`` copies of one task, stepped as a batch on ``n_threads`` threads.

    Args:
        task: a name of ``melacli.env.tasks.TASKS``.
        n_envs: batch size n.
        config: an :class:`EnvConfig` or a dict of overrides of the task's defaults.
        n_threads: 1 (all in the calling thread) or more (the calling thread steps the first
            chunk of envs, a pool the others).
        seed: env ``i`` gets ``seed + i`` at the first reset.
        share_model: all envs step one compiled ``MjModel`` (read-only in ``mj_step``); set
            False when envs will change their model (masses, friction) independently.

    Shapes: observations float32 (n, 25) in the layout of :mod:`melacli.env.layout`; actions
    (n, 12) in [-1, 1]; reward float64 (n,); terminated, truncated bool (n,).
    """

    def __init__(
        self,
        task: str,
        n_envs: int,
        config: EnvConfig | dict[str, Any] | None = None,
        n_threads: int = 1,
        seed: int = 0,
        share_model: bool = True,
        path: EnvPath = "batch",
    ) -> None:
        if n_envs < 1:
            raise MelaError(f"n_envs: {n_envs} must be at least 1")
        cfg = make_config(task, config)
        # randomisation and the torque-speed envelope edit each env's model (the terrain's
        # boxes move in each env's data)
        share_model = share_model and not cfg.randomize.enabled and cfg.motor.model == "peak"
        model = load_model(terrain=cfg.terrain) if share_model else None
        envs = [
            LocomotionEnv(
                task, cfg, model=model if share_model else load_model(terrain=cfg.terrain)
            )
            for _ in range(n_envs)
        ]
        self._setup(envs, n_threads, seed, path)

    @classmethod
    def from_envs(
        cls,
        envs: list[LocomotionEnv],
        n_threads: int = 1,
        seed: int = 0,
        path: EnvPath = "batch",
    ) -> VectorEnv:
        """A batch of existing envs (one task and config; e.g. on a scenario's models)."""
        if not envs:
            raise MelaError("n_envs: 0 must be at least 1")
        venv = cls.__new__(cls)
        venv._setup(list(envs), n_threads, seed, path)
        return venv

    def _setup(self, envs: list[LocomotionEnv], n_threads: int, seed: int, path: str) -> None:
        if n_threads < 1:
            raise MelaError(f"n_threads: {n_threads} must be at least 1")
        if path not in ENV_PATHS:
            raise MelaError(f"env path: '{path}' unknown; choose one of {', '.join(ENV_PATHS)}")
        n_envs = len(envs)
        self.envs = envs
        self.path = path
        self._batch = BatchStepper(envs) if path == "batch" else None
        self.num_envs = n_envs
        self.n_threads = min(n_threads, n_envs)
        self.seed = seed
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, n_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, n_envs)
        self.reward_names = list(self.envs[0].weights)
        # contiguous chunks of env indices, chunk 0 for the calling thread
        self._chunks = [c for c in np.array_split(np.arange(n_envs), self.n_threads) if c.size]
        self._pool = (
            ThreadPoolExecutor(self.n_threads - 1, thread_name_prefix="mela-env")
            if self.n_threads > 1
            else None
        )
        self._seeded = False
        self._obs = np.zeros((n_envs, layout.OBS_DIM), dtype=np.float32)
        self._ep_return = np.zeros(n_envs)
        self._ep_length = np.zeros(n_envs, dtype=np.int64)
        self._closed = False

    # --- batch helpers ------------------------------------------------------------------------
    def _run(self, fn: Any, *args: Any) -> None:
        """Call ``fn(chunk, *args)`` for every chunk, the first in this thread."""
        if self._pool is None:
            fn(self._chunks[0], *args)
            return
        futures: list[Future[None]] = [
            self._pool.submit(fn, chunk, *args) for chunk in self._chunks[1:]
        ]
        try:
            fn(self._chunks[0], *args)
        finally:
            for f in futures:
                f.result()

    # --- gymnasium-like API --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every env; returns obs (n, 25) and infos with ``pose`` (list of n names) and
        ``goal`` (n, 2) world m.

        ``seed``: env ``i`` is reseeded with ``seed + i``; without it the first reset uses the
        constructor's seed and later ones continue each env's generator. ``options`` go to every
        env's ``LocomotionEnv.reset``.
        """
        if seed is None and not self._seeded:
            seed = self.seed
        self._seeded = True
        poses: list[str] = [""] * self.num_envs
        goals = np.zeros((self.num_envs, 2))
        draws: list[list[float] | None] = [None] * self.num_envs

        def work(chunk: np.ndarray) -> None:
            for i in chunk:
                s = None if seed is None else seed + int(i)
                obs, info = self.envs[i].reset(seed=s, options=options)
                self._obs[i] = obs
                poses[i] = info["pose"]
                goals[i] = info["goal"]
                draws[i] = _draws(info)

        self._run(work)
        if self._batch is not None:
            self._batch.sync(range(self.num_envs))
        self._ep_return[:] = 0.0
        self._ep_length[:] = 0
        return self._obs.copy(), {"pose": poses, "goal": goals, "randomization": draws}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Step every env once (one policy period) and reset those that ended.

        Returns obs (n, 25) float32 (the reset observation where an episode ended), reward (n,),
        terminated (n,), truncated (n,) and infos, a dict of arrays over the batch:

        - ``final_obs`` (n, 25): the observation the action led to, before any reset (for
          replay: the next observation of every row, done or not);
        - ``done`` (n,) = terminated | truncated; ``diverged`` (n,): the simulation blew up (the
          env then returns a zero observation, reward 0 and terminated);
        - ``episode_return`` (n,), ``episode_length`` (n,): of the episode this step ended
          (the running values where not done);
        - ``reward_terms``: dict term -> (n,) unweighted table S3 terms (0 where diverged);
        - ``foot_contacts`` (n, 4) bool, ``body_contact`` (n,) bool, ``time`` (n,) s of the
          step before any reset;
        - ``reset_pose`` (list of n names, "" where not reset) and ``goal`` (n, 2), the goal of
          the episode each env is in now.
        """
        if self._closed:
            raise MelaError("VectorEnv: step after close")
        self._require_reset("step")
        actions = self._check_actions(actions)
        if self._batch is not None:
            return self._step_batch(self._batch, actions)
        return self._step_reference(actions)

    def _step_batch(
        self, batch: BatchStepper, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """:meth:`step` on the batch path (see the module docstring)."""
        ctrl = batch.controls(actions)
        self._run(batch.physics, ctrl)
        res = batch.finish()
        self._ep_return += res.reward
        self._ep_length += 1
        ep_return = self._ep_return.copy()
        ep_length = self._ep_length.copy()
        done = res.terminated | res.truncated
        obs = self._obs
        obs[:] = res.obs
        reset_pose = [""] * self.num_envs
        draws: list[list[float] | None] = [None] * self.num_envs
        goals = batch.goals()
        if done.any():
            rows = np.flatnonzero(done)
            for i in rows.tolist():
                env = self.envs[i]
                obs[i], rinfo = env.reset()
                reset_pose[i] = rinfo["pose"]
                draws[i] = _draws(rinfo)
                goals[i] = env.goal
            self._ep_return[rows] = 0.0
            self._ep_length[rows] = 0
            batch.sync(rows)
        infos = {
            "final_obs": res.obs,
            "done": done,
            "diverged": res.diverged,
            "episode_return": ep_return,
            "episode_length": ep_length,
            "reward_terms": res.terms,
            "foot_contacts": res.foot_contacts,
            "body_contact": res.body_contact,
            "time": res.time,
            "reset_pose": reset_pose,
            "randomization": draws,
            "goal": goals,
        }
        return obs.copy(), res.reward, res.terminated, res.truncated, infos

    def _step_reference(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """:meth:`step` on the reference path: each env's ``LocomotionEnv.step``."""
        n = self.num_envs
        obs = self._obs
        final_obs = np.zeros((n, layout.OBS_DIM), dtype=np.float32)
        reward = np.zeros(n)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        diverged = np.zeros(n, dtype=bool)
        terms = {k: np.zeros(n) for k in self.reward_names}
        feet = np.zeros((n, 4), dtype=bool)
        body = np.zeros(n, dtype=bool)
        time_s = np.zeros(n)
        ep_return = np.zeros(n)
        ep_length = np.zeros(n, dtype=np.int64)
        reset_pose = [""] * n
        draws: list[list[float] | None] = [None] * n
        goals = np.zeros((n, 2))

        def work(chunk: np.ndarray) -> None:
            for i in chunk:
                env = self.envs[i]
                o, r, te, tr, info = env.step(actions[i])
                final_obs[i] = o
                reward[i] = r
                terminated[i] = te
                truncated[i] = tr
                diverged[i] = info["diverged"]
                for k, v in info["reward_terms"].items():
                    terms[k][i] = v
                if not info["diverged"]:
                    feet[i] = info["foot_contacts"]
                    body[i] = info["body_contact"]
                time_s[i] = info["time"]
                self._ep_return[i] += r
                self._ep_length[i] += 1
                ep_return[i] = self._ep_return[i]
                ep_length[i] = self._ep_length[i]
                if te or tr:
                    o, rinfo = env.reset()
                    reset_pose[i] = rinfo["pose"]
                    draws[i] = _draws(rinfo)
                    self._ep_return[i] = 0.0
                    self._ep_length[i] = 0
                obs[i] = o
                goals[i] = env.goal

        self._run(work)
        infos = {
            "final_obs": final_obs,
            "done": terminated | truncated,
            "diverged": diverged,
            "episode_return": ep_return,
            "episode_length": ep_length,
            "reward_terms": terms,
            "foot_contacts": feet,
            "body_contact": body,
            "time": time_s,
            "reset_pose": reset_pose,
            "randomization": draws,
            "goal": goals,
        }
        return obs.copy(), reward, terminated, truncated, infos

    # --- exact save / restore ------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue the batch exactly: each env's
        ``LocomotionEnv.get_state()``, the running episode statistics and the current obs."""
        self._require_reset("get_state")
        return {
            "envs": [e.get_state() for e in self.envs],
            "episode_return": self._ep_return.copy(),
            "episode_length": self._ep_length.copy(),
            "obs": self._obs.copy(),
        }

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        """Restore a :meth:`get_state` snapshot; returns the current obs (n, 25)."""
        self._check_snapshot(state)
        for e, st in zip(self.envs, state["envs"]):
            e.set_state(st)
        if self._batch is not None:
            self._batch.sync(range(self.num_envs))
        self._ep_return[:] = state["episode_return"]
        self._ep_length[:] = state["episode_length"]
        self._obs[:] = state["obs"]
        self._seeded = True
        return self._obs.copy()

    # --- access ---------------------------------------------------------------------------------
    @property
    def models(self) -> list[mujoco.MjModel]:
        """The compiled model of each env (the same object n times when shared)."""
        return [e.model for e in self.envs]

    def close(self) -> None:
        """Stop the thread pool and close the envs (renderers); idempotent."""
        if self._closed:
            return
        self._closed = True
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        for e in self.envs:
            e.close()
