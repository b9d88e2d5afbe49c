"""Batch augmentation for the learner: mirror images of sampled transitions
(:mod:`melacli.env.symmetry`, ``sac.mirror``)."""

from __future__ import annotations

import numpy as np
import torch

from melacli.env import symmetry


class Mirror:
    """Replaces a random share ``frac`` of a batch's rows by their left/right mirror images.

    ``obs``/``next_obs`` (B, OBS_DIM) and ``action`` (B, 12) are mirrored; ``reward`` and
    ``done`` are kept (the reward is mirror-invariant). The rows are drawn from ``rng`` (the
    replay's generator, so a resumed run draws the same rows).
    """

    def __init__(self, frac: float, device: torch.device | str = "cpu") -> None:
        self.frac = frac
        self._obs_perm = torch.as_tensor(symmetry.OBS_PERM, device=device)
        self._obs_sign = torch.as_tensor(symmetry.OBS_SIGN, dtype=torch.float32, device=device)
        self._act_perm = torch.as_tensor(symmetry.ACT_PERM, device=device)
        self._act_sign = torch.as_tensor(symmetry.ACT_SIGN, dtype=torch.float32, device=device)

    def __call__(
        self, batch: dict[str, torch.Tensor], rng: np.random.Generator
    ) -> dict[str, torch.Tensor]:
        """The batch with the chosen rows mirrored, in place (returned for chaining)."""
        n = batch["obs"].shape[0]
        rows = torch.from_numpy(np.flatnonzero(rng.random(n) < self.frac)).to(batch["obs"].device)
        if rows.numel() == 0:
            return batch
        for key in ("obs", "next_obs"):
            x = batch[key]
            x[rows] = self.obs(x[rows])
        a = batch["action"]
        a[rows] = self.action(a[rows])
        return batch

    def obs(self, x: torch.Tensor) -> torch.Tensor:
        """Mirror images of observations (B, OBS_DIM)."""
        return x[:, self._obs_perm] * self._obs_sign

    def action(self, a: torch.Tensor) -> torch.Tensor:
        """Mirror images of actions (B, 12) in [-1, 1] (or of their tanh-free means: the map
        is a signed permutation, so it commutes with tanh)."""
        return a[:, self._act_perm] * self._act_sign
