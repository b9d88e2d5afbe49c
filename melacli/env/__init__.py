"""The Jueying environments; importing this registers ``mela/FallRecovery-v0``,
``mela/Trotting-v0`` and ``mela/TargetFollowing-v0`` with gymnasium."""

from __future__ import annotations

import gymnasium as gym

from melacli.env.locomotion import LocomotionEnv
from melacli.env.tasks import TASKS

for _name, _spec in TASKS.items():
    if _spec.env_id not in gym.registry:
        gym.register(
            _spec.env_id,
            entry_point="melacli.env.locomotion:LocomotionEnv",
            kwargs={"task": _name},
            disable_env_checker=True,
        )

__all__ = ["LocomotionEnv", "TASKS"]
