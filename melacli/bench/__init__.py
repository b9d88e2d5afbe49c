"""Benchmarks behind ``mela bench``: environment speed (:mod:`melacli.bench.env`) and learner
throughput (:mod:`melacli.bench.learner`), the whole training loop against Stable-Baselines3
(:mod:`melacli.bench.train`) and peak memory (:mod:`melacli.bench.memory`); each
configuration of the last two runs in its own process (:mod:`melacli.bench.isolated`).

May import :mod:`melacli.errors`, :mod:`melacli.checkpoint`, :mod:`melacli.env`,
:mod:`melacli.nets` and :mod:`melacli.train`; never eval, export, analysis or the CLI.
"""
