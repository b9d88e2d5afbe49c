"""The replay buffer: preallocated numpy arrays, circular, with its own seeded RNG.

Stored per transition: ``obs`` (obs_dim,) float32, ``action`` (act_dim,) float32 in [-1, 1],
``reward`` float32, ``next_obs`` (obs_dim,) float32 and ``done`` float32 (1 only on a true
termination; a time-limit truncation is stored with done = 0 so its value is bootstrapped).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from melacli.env import layout

FIELDS = ("obs", "action", "reward", "next_obs", "done")


class ReplayBuffer:
    """Fixed-capacity circular buffer; once full, the oldest transitions are overwritten.

    ``sample(batch_size)`` draws uniformly (with replacement) from the filled part and returns
    tensors on ``device``: obs (B, obs_dim), action (B, act_dim), reward (B,), next_obs
    (B, obs_dim), done (B,).
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int = layout.OBS_DIM,
        act_dim: int = layout.ACT_DIM,
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.device = torch.device(device)
        self.rng = np.random.default_rng(seed)
        self.data: dict[str, np.ndarray] = {
            "obs": np.zeros((capacity, obs_dim), np.float32),
            "action": np.zeros((capacity, act_dim), np.float32),
            "reward": np.zeros(capacity, np.float32),
            "next_obs": np.zeros((capacity, obs_dim), np.float32),
            "done": np.zeros(capacity, np.float32),
        }
        # torch views of the arrays (same memory): index_select releases the GIL, numpy's
        # fancy indexing does not, so a batch gathered on one thread does not stall another
        self._views = {name: torch.from_numpy(arr) for name, arr in self.data.items()}
        self.ptr = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add_batch(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        next_obs: np.ndarray,
        done: np.ndarray | list[bool] | list[float],
    ) -> None:
        """Append K transitions: obs (K, obs_dim), action (K, act_dim), reward (K,),
        next_obs (K, obs_dim), done (K,) (bool or float; true terminations only)."""
        values = {
            "obs": np.asarray(obs, np.float32).reshape(-1, self.obs_dim),
            "action": np.asarray(action, np.float32).reshape(-1, self.act_dim),
            "reward": np.asarray(reward, np.float32).reshape(-1),
            "next_obs": np.asarray(next_obs, np.float32).reshape(-1, self.obs_dim),
            "done": np.asarray(done, np.float32).reshape(-1),
        }
        k = values["obs"].shape[0]
        for name, v in values.items():
            if v.shape[0] != k:
                raise ValueError(f"add_batch: {name} has {v.shape[0]} rows, obs has {k}")
        if k > self.capacity:  # only the newest `capacity` survive
            values = {n: v[-self.capacity :] for n, v in values.items()}
            self.ptr = (self.ptr + k - self.capacity) % self.capacity
            k = self.capacity
        idx = (self.ptr + np.arange(k)) % self.capacity
        for name, v in values.items():
            self.data[name][idx] = v
        self.ptr = int((self.ptr + k) % self.capacity)
        self.size = int(min(self.size + k, self.capacity))

    def add(
        self,
        obs: np.ndarray,
        action: np.ndarray,
        reward: float,
        next_obs: np.ndarray,
        done: bool | float,
    ) -> None:
        """Append one transition (unbatched arrays)."""
        self.add_batch(
            obs[None], action[None], np.array([reward]), next_obs[None], np.array([done])
        )

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """Uniform indices (batch_size,) into the filled part."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        return self.rng.integers(0, self.size, size=batch_size)

    def sample(self, batch_size: int) -> dict[str, torch.Tensor]:
        """A uniform batch as a dict of float32 tensors on ``device`` (see class docstring).

        The rows are copies: adding transitions afterwards does not change a drawn batch.
        """
        idx = torch.from_numpy(self.sample_indices(batch_size))
        return {
            name: view.index_select(0, idx).to(self.device, non_blocking=True)
            for name, view in self._views.items()
        }

    def state_dict(self, copy: bool = True) -> dict[str, Any]:
        """Filled arrays, write pointer and RNG state.

        ``copy=True``: numpy copies (safe to keep while the buffer changes). ``copy=False``:
        torch tensors sharing the buffer's memory, for writing a checkpoint at once without
        doubling the replay in memory (torch.save stores tensors compactly, numpy arrays not).
        """
        arrays = {
            name: arr[: self.size].copy() if copy else torch.from_numpy(arr[: self.size])
            for name, arr in self.data.items()
        }
        return {
            "capacity": self.capacity,
            "ptr": self.ptr,
            "size": self.size,
            "rng": self.rng.bit_generator.state,
            **arrays,
        }

    def extend_from_state(self, state: dict[str, Any]) -> int:
        """Append the transitions of another buffer's :meth:`state_dict`, oldest first (so the
        newest ``capacity`` of them are kept); this buffer's RNG is untouched. Returns how many
        transitions this buffer holds from it."""
        size, ptr = int(state["size"]), int(state["ptr"])
        # a buffer that wrapped (full) holds its oldest transition at ptr
        order = np.roll(np.arange(size), -ptr) if size == int(state["capacity"]) else None
        fields = {}
        for name in FIELDS:
            arr = np.asarray(state[name], np.float32)
            if arr.shape[1:] != self.data[name].shape[1:] or arr.shape[0] != size:
                raise ValueError(f"replay field {name}: shape {arr.shape} does not fit")
            fields[name] = arr if order is None else arr[order]
        self.add_batch(
            fields["obs"], fields["action"], fields["reward"], fields["next_obs"], fields["done"]
        )
        return min(size, self.capacity)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` output into a buffer of the same capacity and shapes."""
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} != {self.capacity}")
        size = int(state["size"])
        for name in FIELDS:
            arr = np.asarray(state[name], np.float32)
            if arr.shape[1:] != self.data[name].shape[1:] or arr.shape[0] != size:
                raise ValueError(f"replay field {name}: shape {arr.shape} does not fit")
            self.data[name][:size] = arr
            self.data[name][size:] = 0
        self.ptr = int(state["ptr"])
        self.size = size
        self.rng.bit_generator.state = state["rng"]
