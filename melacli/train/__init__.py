"""Training (``mela pretrain``, ``mela cotrain``).

Inside: :mod:`~melacli.train.runconfig` (the run config models and presets per stage),
:mod:`~melacli.train.sacconfig` (SACConfig), :mod:`~melacli.train.sac` (the agent),
:mod:`~melacli.train.losses` (policy log-prob and the SAC losses with the smoothing term and
the gate's balance loss), :mod:`~melacli.train.optim` (device,
allocator, fused-Adam step), :mod:`~melacli.train.replay` (the replay buffer),
:mod:`~melacli.train.trainer` (the loop: envs, updates, evaluation, checkpoints),
:mod:`~melacli.train.stages` (the stage 1 and 2 runners and ``--resume``),
:mod:`~melacli.train.metrics` (metrics CSV and the learning curve),
:mod:`~melacli.train.imitation` (the trotting expert's reference initialisation),
:mod:`~melacli.train.copies` (trotting copies fitted to a steering or in-place reference before
stage 2) and :mod:`~melacli.train.gate_init` (how the stage-2 gate starts).

May import :mod:`melacli.config`, :mod:`melacli.errors`, :mod:`melacli.checkpoint`,
:mod:`melacli.env`, :mod:`melacli.nets` and :mod:`melacli.eval.episodes` (the trainer's
evaluation episodes); never export, analysis, bench or the CLI.
"""
