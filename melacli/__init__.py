"""mela: Multi-Expert Learning Architecture for legged robots on MuJoCo.

Packages by role, each importing only the layers above it in this list:

1. ``errors``, ``paths`` (where ``robots/`` and ``presets/`` are), ``config`` (strict models,
   presets, ``--set``), ``render`` (headless GL, video files): no other melacli imports;
2. ``env/``: the robot, the physics accessors, control, gait, rewards, tasks, the env and
   its vectorised batches;
3. ``nets/``: experts, gate, MELA and MoE actors, critics;
4. ``checkpoint``: run folders, policy and checkpoint files, atomic writes;
5. ``export/``: deployable files (one module per format), parity check, sidecar;
6. ``eval/``: scenarios, the ``mela eval`` runner, metrics, video, baseline, and the task
   episodes the trainer evaluates with;
7. ``train/``: SAC, replay, the loop, the stage runners, metrics, run configs;
8. ``analysis/`` and ``bench/``;
9. ``cli/``: the ``mela`` command; nothing imports it.
"""

__version__ = "0.1.0"
