"""Evaluation (``mela eval``): scenarios, the runner, metrics, video and the baseline."""
