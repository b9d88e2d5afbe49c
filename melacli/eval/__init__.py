"""Evaluation (``mela eval``) and the episodes the trainer evaluates with.

Inside: :mod:`~melacli.eval.scenarios` (the registry, one module per family),
:mod:`~melacli.eval.runner` (:func:`~melacli.eval.runner.evaluate`: episodes on worker
processes, the output folder), :mod:`~melacli.eval.policies` (what ``--policy`` accepts),
:mod:`~melacli.eval.rollout` (one recorded scenario episode), :mod:`~melacli.eval.results`
(``summary.json`` and ``traces.h5``), :mod:`~melacli.eval.metrics` (traces and every metric),
:mod:`~melacli.eval.video` (MP4 with the gate panel), :mod:`~melacli.eval.baseline` (the
hand-engineered controller), :mod:`~melacli.eval.episodes` (a seeded task episode and its
success rule, used by the trainer).

May import :mod:`melacli.config`, :mod:`melacli.errors`, :mod:`melacli.render`,
:mod:`melacli.checkpoint`, :mod:`melacli.env` and :mod:`melacli.export`; never train,
analysis, bench or the CLI.
"""
