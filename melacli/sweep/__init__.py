"""``mela sweep``: grids of ``pretrain``/``cotrain`` runs over seeds, presets, architectures and
``--set`` values, run as Ray tasks (local Ray by default, a cluster with ``--address``).

Modules: :mod:`~melacli.sweep.spec` (what to run), :mod:`~melacli.sweep.folder` (the sweep
folder and ``sweep.json``), :mod:`~melacli.sweep.task` (one run, inside a Ray task),
:mod:`~melacli.sweep.runner` (submit, watch, stop), :mod:`~melacli.sweep.summary` (tables,
statistics across seeds, learning curves).
"""
