"""Benchmarks behind ``mela bench``: environment speed (:mod:`melacli.bench.env`) and learner
throughput (:mod:`melacli.bench.learner`)."""
