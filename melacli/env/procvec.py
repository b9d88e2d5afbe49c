"""A :class:`VectorEnv` split over worker processes, for training loops whose learner runs in
the main process.

Why processes: the trainer's learner thread and the env threads of an in-process
:class:`VectorEnv` share one GIL. Every torch op and every env's Python step (observation,
reward) needs it, so on a 2-core machine the two convoy and the loop uses ~1.2 cores (see
``mela bench train``). Here each worker process owns a contiguous chunk of the envs as its own
single-threaded :class:`VectorEnv`; the main process only hands over actions and takes the
results. ``step`` goes through shared memory (``ipc="shm"``, default): each worker has one
block holding its actions and every array a step returns, and the pipe carries only a one-byte
request and a tiny answer (the reset poses of rows that reset, usually none). ``ipc="pipe"``
pickles the whole answer through the pipe instead (the former protocol, kept for
``tests`` and ``mela bench env``'s comparison). Other commands (reset, get_state,
set_state) are rare and always pickled.

Results are identical to ``VectorEnv(task, n_envs, config, seed=seed)`` for any number of
workers: env ``i`` is the same ``LocomotionEnv`` with the same seed (worker ``w`` starting at
env ``k`` is seeded ``seed + k``), stepped by the same code. ``get_state``/``set_state`` give
the same snapshot layout as ``VectorEnv``, so checkpoints move between the two.

Workers ignore SIGINT and, while their parent lives, SIGTERM (the trainer saves on them, which
needs the workers' env states); they exit when the parent closes their pipe or dies. The parent
has one shutdown path, :meth:`ProcVectorEnv.close` (ask, wait 5 s, kill), which also runs at
interpreter exit, before multiprocessing's own exit handler would wait forever on a worker that
ignores its SIGTERM.
"""

from __future__ import annotations

import atexit
import ctypes
import functools
import multiprocessing as mp
import os
import pickle
import signal
import traceback
import weakref
from multiprocessing.connection import Connection
from typing import Any, Literal

import gymnasium as gym
import numpy as np

from melacli.env import layout
from melacli.env.config import EnvConfig
from melacli.env.vector import ENV_PATHS, BatchEnv, EnvPath
from melacli.errors import MelaError

Ipc = Literal["shm", "pipe"]
IPC_MODES: tuple[str, ...] = ("shm", "pipe")

_STEP = b"s"
"""The one-byte step request of the shared-memory protocol."""


def _step_layout(n: int, n_terms: int) -> dict[str, tuple[tuple[int, ...], type]]:
    """Name -> (shape, dtype) of the arrays in a worker's shared block for ``n`` envs and
    ``n_terms`` reward terms: the actions in, everything ``VectorEnv.step`` returns out."""
    return {
        "actions": ((n, layout.ACT_DIM), np.float64),  # float32 and float64 both travel exact
        "obs": ((n, layout.OBS_DIM), np.float32),
        "final_obs": ((n, layout.OBS_DIM), np.float32),
        "reward": ((n,), np.float64),
        "terminated": ((n,), np.bool_),
        "truncated": ((n,), np.bool_),
        "done": ((n,), np.bool_),
        "diverged": ((n,), np.bool_),
        "episode_return": ((n,), np.float64),
        "episode_length": ((n,), np.int64),
        "reward_terms": ((n_terms, n), np.float64),
        "foot_contacts": ((n, 4), np.bool_),
        "body_contact": ((n,), np.bool_),
        "time": ((n,), np.float64),
        "goal": ((n, 2), np.float64),
    }


def _block_size(n: int, n_terms: int) -> int:
    """Bytes of a shared block (each array 8-byte aligned)."""
    size = 0
    for shape, dtype in _step_layout(n, n_terms).values():
        size += -(-int(np.prod(shape)) * np.dtype(dtype).itemsize // 8) * 8
    return size


def _block_views(buf: Any, n: int, n_terms: int) -> dict[str, np.ndarray]:
    """Numpy views of the arrays of ``_step_layout`` over the shared buffer ``buf``."""
    raw = np.frombuffer(buf, dtype=np.uint8)
    views, off = {}, 0
    for name, (shape, dtype) in _step_layout(n, n_terms).items():
        nbytes = int(np.prod(shape)) * np.dtype(dtype).itemsize
        views[name] = raw[off : off + nbytes].view(dtype).reshape(shape)
        off += -(-nbytes // 8) * 8
    return views


def _write_step(views: dict[str, np.ndarray], out: tuple, names: list[str]) -> list[tuple]:
    """Put one ``VectorEnv.step`` answer into the shared views; returns the (row, pose,
    randomisation draws) triples of the rows that reset (the only part that travels through
    the pipe)."""
    obs, reward, terminated, truncated, info = out
    views["obs"][:] = obs
    views["reward"][:] = reward
    views["terminated"][:] = terminated
    views["truncated"][:] = truncated
    for key in ("final_obs", "done", "diverged", "episode_return", "episode_length"):
        views[key][:] = info[key]
    for key in ("foot_contacts", "body_contact", "time", "goal"):
        views[key][:] = info[key]
    terms = views["reward_terms"]
    for j, name in enumerate(names):
        terms[j] = info["reward_terms"][name]
    draws = info.get("randomization") or [None] * len(info["reset_pose"])
    return [(i, p, draws[i]) for i, p in enumerate(info["reset_pose"]) if p]


def _worker(
    conn: Connection,
    task: str,
    config: dict[str, Any],
    n_envs: int,
    seed: int,
    path: EnvPath,
    block: Any,
) -> None:
    """Worker loop: build a ``VectorEnv`` of ``n_envs`` and answer ``(command, payload)``
    messages, or the one-byte step request of the shared ``block`` (None: no shared memory)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def on_term(signum: int, frame: Any) -> None:
        if os.getppid() != parent:  # orphaned: nobody will ask us to close
            os._exit(0)

    signal.signal(signal.SIGTERM, on_term)
    from melacli.env.vector import VectorEnv

    venv = None
    try:
        venv = VectorEnv(task, n_envs, config, n_threads=1, seed=seed, path=path)
        names = venv.reward_names
        views = None if block is None else _block_views(block, n_envs, len(names))
        spaces = (venv.single_observation_space, venv.single_action_space)
        conn.send(("ok", (names, *spaces)))
        while True:
            try:
                msg = conn.recv_bytes()
            except (EOFError, OSError):
                break
            if msg == _STEP and views is not None:
                try:
                    resets = _write_step(views, venv.step(views["actions"].copy()), names)
                    conn.send(("ok", resets))
                except MelaError as e:
                    conn.send(("mela", str(e)))
                except Exception:  # noqa: BLE001 - reported to the parent, which raises it
                    conn.send(("error", traceback.format_exc()))
                continue
            cmd, payload = pickle.loads(msg)
            try:
                if cmd == "step":
                    out: Any = venv.step(payload)
                elif cmd == "reset":
                    out = venv.reset(**payload)
                elif cmd == "get_state":
                    out = venv.get_state()
                elif cmd == "set_state":
                    out = venv.set_state(payload)
                elif cmd == "close":
                    conn.send(("ok", None))
                    break
                else:
                    raise MelaError(f"ProcVectorEnv worker: unknown command {cmd!r}")
                conn.send(("ok", out))
            except MelaError as e:
                conn.send(("mela", str(e)))
            except Exception:  # noqa: BLE001 - reported to the parent, which raises it
                conn.send(("error", traceback.format_exc()))
    except Exception as e:  # noqa: BLE001 - construction failed: report once and exit
        kind = "mela" if isinstance(e, MelaError) else "error"
        try:
            conn.send((kind, str(e) if kind == "mela" else traceback.format_exc()))
        except OSError:
            pass
    finally:
        if venv is not None:
            venv.close()
        conn.close()


def _close_at_exit(ref: weakref.ref) -> None:
    venv = ref()
    if venv is not None:
        venv.close()


def _concat_infos(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Join per-worker info dicts along the batch axis (arrays, lists and reward-term dicts)."""
    out: dict[str, Any] = {}
    for key, first in parts[0].items():
        values = [p[key] for p in parts]
        if isinstance(first, dict):
            out[key] = {k: np.concatenate([v[k] for v in values]) for k in first}
        elif isinstance(first, list):
            out[key] = [x for v in values for x in v]
        else:
            out[key] = np.concatenate(values)
    return out


class ProcVectorEnv(BatchEnv):
    """``n_envs`` copies of one task stepped in ``n_workers`` processes (same API as VectorEnv:
    ``reset``, ``step``, ``get_state``, ``set_state``, ``close``, ``reward_names``, spaces).

    Args:
        task: a name of ``melacli.env.tasks.TASKS``.
        n_envs: batch size n.
        config: an :class:`EnvConfig` or a dict of overrides of the task's defaults.
        n_workers: processes (at most n_envs); worker ``w`` steps a contiguous chunk of envs.
        seed: env ``i`` gets ``seed + i`` at the first reset.
        path: how the workers compute a step, ``"batch"`` or ``"reference"`` (see
            :class:`melacli.env.vector.VectorEnv`).
        ipc: how ``step`` talks to the workers: ``"shm"`` (shared blocks, a one-byte request)
            or ``"pipe"`` (the whole answer pickled through the pipe).

    Shapes as :class:`melacli.env.vector.VectorEnv`.
    """

    def __init__(
        self,
        task: str,
        n_envs: int,
        config: EnvConfig | dict[str, Any] | None = None,
        n_workers: int = 2,
        seed: int = 0,
        path: EnvPath = "batch",
        ipc: Ipc = "shm",
    ) -> None:
        from melacli.env.locomotion import make_config

        if ipc not in IPC_MODES:
            raise MelaError(f"ipc: '{ipc}' unknown; choose one of {', '.join(IPC_MODES)}")
        if n_envs < 1:
            raise MelaError(f"n_envs: {n_envs} must be at least 1")
        if n_workers < 1:
            raise MelaError(f"env_processes: {n_workers} must be at least 1")
        if path not in ENV_PATHS:
            raise MelaError(f"env path: '{path}' unknown; choose one of {', '.join(ENV_PATHS)}")
        cfg = make_config(task, config)  # a bad config fails here, before any worker starts
        self.num_envs = n_envs
        self.seed = seed
        chunks = [c for c in np.array_split(np.arange(n_envs), min(n_workers, n_envs)) if c.size]
        self._starts = [int(c[0]) for c in chunks]
        self._sizes = [int(c.size) for c in chunks]
        ctx = mp.get_context("spawn")  # never fork a process that runs torch threads
        self._conns: list[Connection] = []
        self._procs: list[Any] = []
        self._closed = False
        # at exit, close before multiprocessing joins the workers (atexit runs last-in first)
        self._atexit = functools.partial(_close_at_exit, weakref.ref(self))
        atexit.register(self._atexit)
        cfg_dict = cfg.model_dump(mode="json")
        self.ipc = ipc
        # the names of LocomotionEnv.weights, known before any worker starts
        n_terms = sum(1 for w in cfg.reward.model_dump().values() if w != 0.0)
        self._views: list[dict[str, np.ndarray]] = []
        for start, size in zip(self._starts, self._sizes):
            parent, child = ctx.Pipe()
            block = None
            if ipc == "shm":
                block = ctx.RawArray(ctypes.c_uint8, _block_size(size, n_terms))
                self._views.append(_block_views(block, size, n_terms))
            p = ctx.Process(
                target=_worker,
                args=(child, task, cfg_dict, size, seed + start, path, block),
                name=f"mela-env-{start}",
                daemon=True,
            )
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)
        try:
            answers = self._gather()  # each worker: reward names and spaces
        except BaseException:
            self.close()
            raise
        self.reward_names: list[str] = answers[0][0]
        self.single_observation_space, self.single_action_space = answers[0][1:]
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, n_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, n_envs)
        self._seeded = False

    # --- protocol -------------------------------------------------------------------------------
    def _gather(self) -> list[Any]:
        """One answer from every worker, in order; a worker's error is raised here."""
        answers = []
        for conn, p in zip(self._conns, self._procs):
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError) as e:
                raise MelaError(
                    f"train.env_processes: env worker {p.name} exited (code {p.exitcode}); a "
                    "script that trains must start from `if __name__ == '__main__':` (workers "
                    "are spawned), or set train.env_processes=0"
                ) from e
            answers.append((kind, payload))
        for kind, payload in answers:
            if kind == "mela":
                raise MelaError(payload)
            if kind == "error":
                raise RuntimeError(f"env worker failed:\n{payload}")
        return [payload for _, payload in answers]

    def _call(self, cmd: str, payloads: list[Any] | None = None) -> list[Any]:
        if self._closed:
            raise MelaError(f"ProcVectorEnv: {cmd} after close")
        for i, conn in enumerate(self._conns):
            try:
                conn.send((cmd, None if payloads is None else payloads[i]))
            except OSError:
                pass  # a dead worker: _gather names it
        return self._gather()

    def _split(self, arr: np.ndarray) -> list[np.ndarray]:
        return [arr[s : s + n] for s, n in zip(self._starts, self._sizes)]

    # --- gymnasium-like API ---------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """As :meth:`VectorEnv.reset` (``seed``: env ``i`` is reseeded with ``seed + i``)."""
        payloads = [
            {"seed": None if seed is None else seed + s, "options": options} for s in self._starts
        ]
        parts = self._call("reset", payloads)
        self._seeded = True
        obs = np.concatenate([p[0] for p in parts])
        return obs, _concat_infos([p[1] for p in parts])

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """As :meth:`VectorEnv.step`: obs, reward, terminated, truncated, infos over the batch."""
        self._require_reset("step")
        actions = self._check_actions(actions)
        if self._views:
            return self._step_shared(actions)
        parts = self._call("step", self._split(actions))
        if len(parts) == 1:
            return parts[0]  # one worker: its freshly unpickled answer is the batch
        obs, reward, term, trunc = (np.concatenate([p[j] for p in parts]) for j in range(4))
        return obs, reward, term, trunc, _concat_infos([p[4] for p in parts])

    def _step_shared(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """:meth:`step` through the shared blocks: actions in, a one-byte request each, then
        every array copied out (the next step overwrites the blocks)."""
        if self._closed:
            raise MelaError("ProcVectorEnv: step after close")
        for views, part, conn in zip(self._views, self._split(actions), self._conns):
            views["actions"][:] = part
            try:
                conn.send_bytes(_STEP)
            except OSError:
                pass  # a dead worker: _gather names it
        resets = self._gather()

        def cat(key: str, axis: int = 0) -> np.ndarray:
            if len(self._views) == 1:
                return self._views[0][key].copy()
            return np.concatenate([v[key] for v in self._views], axis=axis)

        terms = cat("reward_terms", axis=1)  # (n_terms, n)
        reset_pose = [""] * self.num_envs
        draws: list[list[float] | None] = [None] * self.num_envs
        for start, rows in zip(self._starts, resets):
            for i, pose, drawn in rows:
                reset_pose[start + i] = pose
                draws[start + i] = drawn
        infos = {
            "final_obs": cat("final_obs"),
            "done": cat("done"),
            "diverged": cat("diverged"),
            "episode_return": cat("episode_return"),
            "episode_length": cat("episode_length"),
            "reward_terms": {name: terms[j] for j, name in enumerate(self.reward_names)},
            "foot_contacts": cat("foot_contacts"),
            "body_contact": cat("body_contact"),
            "time": cat("time"),
            "reset_pose": reset_pose,
            "randomization": draws,
            "goal": cat("goal"),
        }
        return cat("obs"), cat("reward"), cat("terminated"), cat("truncated"), infos

    # --- exact save / restore -------------------------------------------------------------------
    def get_state(self) -> dict[str, Any]:
        """The :meth:`VectorEnv.get_state` snapshot of the whole batch."""
        self._require_reset("get_state")
        parts = self._call("get_state")
        return {
            "envs": [e for p in parts for e in p["envs"]],
            "episode_return": np.concatenate([p["episode_return"] for p in parts]),
            "episode_length": np.concatenate([p["episode_length"] for p in parts]),
            "obs": np.concatenate([p["obs"] for p in parts]),
        }

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        """Restore a :meth:`get_state` snapshot (of a VectorEnv or ProcVectorEnv of n envs)."""
        self._check_snapshot(state)
        payloads = [
            {
                "envs": state["envs"][s : s + n],
                "episode_return": np.asarray(state["episode_return"])[s : s + n],
                "episode_length": np.asarray(state["episode_length"])[s : s + n],
                "obs": np.asarray(state["obs"])[s : s + n],
            }
            for s, n in zip(self._starts, self._sizes)
        ]
        parts = self._call("set_state", payloads)
        self._seeded = True
        return np.concatenate(parts)

    def worker_peak_rss_mb(self) -> list[float | None]:
        """Peak resident memory of each live worker (MiB, Linux ``VmHWM``; None elsewhere)."""
        out: list[float | None] = []
        for p in self._procs:
            try:
                status = open(f"/proc/{p.pid}/status").read()  # noqa: SIM115 - tiny read
                kib = next(ln for ln in status.splitlines() if ln.startswith("VmHWM:")).split()[1]
                out.append(int(kib) / 1024)
            except (OSError, StopIteration, ValueError, IndexError):
                out.append(None)
        return out

    def close(self) -> None:
        """Ask the workers to exit and join them (killed after 5 s); idempotent."""
        if self._closed:
            return
        self._closed = True
        atexit.unregister(self._atexit)
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except OSError:
                pass
        for conn, p in zip(self._conns, self._procs):
            p.join(timeout=5)
            if p.is_alive():
                p.kill()
                p.join()
            conn.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
