"""The Jueying environments; importing this registers ``mela/FallRecovery-v0``,
``mela/Trotting-v0`` and ``mela/TargetFollowing-v0`` with gymnasium.

Inside: :mod:`~melacli.env.robot` (MJCF names, joint table, action bounds), ``physics``
(state accessors on MuJoCo data), ``control`` (action filter), ``gait`` (reference trot),
``rewards`` (table S3 terms), ``tasks`` (the three tasks and their weights), ``config`` (the
env's config models), ``layout`` (the 25-float observation), ``poses`` and ``keyframes``,
``locomotion`` (:class:`LocomotionEnv`, the per-env reference), ``batch`` and ``batch_rewards``
(one step of many envs in numpy over stacked arrays), ``vector`` and ``procvec`` (batches on
threads or worker processes), ``watch`` (scripted rollouts for ``mela env watch``).

May import only :mod:`melacli.config`, :mod:`melacli.errors` and :mod:`melacli.paths`; never
nets, train, eval, export, analysis, bench or the CLI.
"""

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
