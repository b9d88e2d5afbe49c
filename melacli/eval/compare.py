"""Several policies on the same scenarios, side by side (``mela eval --policy A --policy B ...``).

Each policy is evaluated into its own sub-folder with the same seeds; :func:`compare` then joins
their ``summary.json`` entries into one ``comparison.json``: per scenario, each policy's success
(with its Wilson interval) and the mean of each metric, and per *group* of policies (the same
architecture and task, e.g. three MELA seeds against three MoE seeds) the mean and sample
standard deviation across the group's members, and the policies with the highest success
(``best``: e.g. which of a run's snapshots to keep).
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

COMPARISON_FORMAT = "mela-eval-comparison"


def policy_label(spec: str, taken: set[str]) -> str:
    """A short, unique, file-name-safe label of a ``--policy`` value (its last path part)."""
    path = Path(spec.rstrip("/"))
    base = path.name or spec
    base = re.sub(r"\.(pt|onnx|npz)$", "", base)
    if path.parent.name == "snapshots" and path.parent.parent.name:  # RUN/snapshots/policy-N.pt
        base = f"{path.parent.parent.name}-{re.sub(r'^policy-', '', base)}"
    base = re.sub(r"[^A-Za-z0-9._-]+", "_", base) or "policy"
    label, k = base, 2
    while label in taken:
        label, k = f"{base}-{k}", k + 1
    taken.add(label)
    return label


def group_of(policy: dict[str, Any]) -> str:
    """The group a policy's figures are pooled in: architecture, expert count and task, e.g.
    ``mela-8/target-following`` or ``expert/trotting``."""
    arch = str(policy.get("arch") or policy.get("kind") or "policy")
    n = int(policy.get("n_experts") or 0)
    task = policy.get("task")
    name = f"{arch}-{n}" if n else arch
    return f"{name}/{task}" if task else name


def _mean_sd(values: list[float]) -> dict[str, float | int | None]:
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return {"mean": None, "sd": None, "n": 0}
    m = sum(v) / len(v)
    sd = math.sqrt(sum((x - m) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else 0.0
    return {"mean": m, "sd": sd, "n": len(v)}


def compare(entries: list[tuple[str, dict[str, Any]]]) -> dict[str, Any]:
    """Join ``(label, summary.json)`` pairs into one comparison (see the module docstring)."""
    labels = [label for label, _ in entries]
    groups: dict[str, list[str]] = {}
    for label, summary in entries:
        groups.setdefault(group_of(summary["policy"]), []).append(label)
    scenarios: dict[str, Any] = {}
    names = list(entries[0][1]["scenarios"]) if entries else []
    for name in names:
        per: dict[str, Any] = {}
        for label, summary in entries:
            s = summary["scenarios"][name]
            per[label] = {
                "success_rate": s["success_rate"],
                "success_ci95": s["success_ci95"],
                "episodes": s["episodes"],
                "metrics": {k: m.get("mean") for k, m in s["metrics"].items()},
            }
        keys: list[str] = []
        for p in per.values():
            keys += [k for k in p["metrics"] if k not in keys]
        pooled = {}
        for g, members in groups.items():
            pooled[g] = {
                "members": members,
                "success_rate": _mean_sd([per[m]["success_rate"] for m in members]),
                "metrics": {k: _mean_sd([per[m]["metrics"].get(k) for m in members]) for k in keys},
            }
        top = max((p["success_rate"] or 0.0) for p in per.values()) if per else 0.0
        best = [lab for lab, p in per.items() if (p["success_rate"] or 0.0) == top]
        scenarios[name] = {"policies": per, "groups": pooled, "best": best}
    return {
        "format": COMPARISON_FORMAT,
        "policies": {label: summary["policy"] for label, summary in entries},
        "folders": {label: label for label in labels},
        "groups": groups,
        "scenarios": scenarios,
    }
