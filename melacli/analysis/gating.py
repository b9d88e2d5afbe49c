"""``mela analyze gating``: how the gate activates the experts (Fig. 4A, table S1, fig. S12, S21).

- Fig. 4A / table S1: the mean gate weight of every expert over the steps of each motor skill
  (labels by :mod:`melacli.analysis.skills`) and the two most active experts per skill.
- fig. S12: the expert weights over time with the locomotion-mode boundaries, and the summed
  weight of the two most active experts of each mode (the paper's expert groups, fig. S12C-E).
- fig. S21: through the first disturbance (push) of the rollout, every expert's own action beside
  the synthesised action, with the phases before / during / after the push.

Output ``gating.h5`` (layout ``SCHEMA``; experts numbered from 0) and PNG figures.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from melacli.analysis import pyplot
from melacli.analysis import skills as S
from melacli.analysis.h5 import write_h5
from melacli.analysis.rollout import PolicyOutputs, Traces
from melacli.env import robot

SCHEMA: dict[str, str] = {
    "skills/names": "(8,) str motor skills i-viii (Fig. 4A rows)",
    "skills/label": "(T,) int8 skill index of every step",
    "skills/counts": "(8,) int steps labelled with each skill",
    "activation/matrix": "(8, N) float mean gate weight of expert n over the steps of skill s; "
    "NaN where a skill has no step (Fig. 4A)",
    "activation/top2": "(8, 2) int the two most active experts per skill, -1 if none (table S1)",
    "activation/dominant": "(N,) bool expert n has the largest mean weight of some skill",
    "activation/in_top2": "(N,) bool expert n is one of the two most active of some skill "
    "(a highlighted cell of table S1)",
    "timeseries/time_s": "(T,) s, time running on across episodes (fig. S12)",
    "timeseries/episode": "(T,) int episode index",
    "timeseries/gate": "(T, N) gate weights alpha_n",
    "timeseries/mode": "(T,) int8 locomotion mode index (modes/names)",
    "timeseries/boundaries_s": "(K,) s, times where the mode or the episode changes",
    "modes/names": "(4,) str locomotion modes",
    "modes/segments": "(M, 3) int rows (start step, stop step, mode)",
    "modes/top2": "(4, 2) int the two most active experts per mode, -1 if none",
    "modes/group_sum": "(T, 4) summed weight of each mode's top-2 experts (fig. S12C-E)",
    "disturbance/time_s": "(W,) s from the push onset (negative before); W = 0 without a push",
    "disturbance/phase": "(W,) int8 0 before, 1 during, 2 after the push (fig. S21 bars)",
    "disturbance/phase_names": "(3,) str phase names",
    "disturbance/expert_actions": "(N, W, 12) each expert's own action in [-1, 1]",
    "disturbance/synthesised_action": "(W, 12) the synthesised (MELA/MoE) action in [-1, 1]",
    "disturbance/joint_names": "(12,) str joints of the action columns",
}

PHASES = ("before", "impact", "recovery")
Progress = Callable[[str, int, int], None]


def activation_matrix(
    gate: np.ndarray, labels: np.ndarray, n_labels: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean gate weight per label: ``gate (T, N), labels (T,)`` -> ``(matrix (L, N) with NaN
    rows for empty labels, counts (L,), top2 (L, 2) with -1 for empty labels)``."""
    n = gate.shape[1]
    mat = np.full((n_labels, n), np.nan)
    counts = np.bincount(np.asarray(labels, np.int64), minlength=n_labels)[:n_labels]
    top2 = np.full((n_labels, 2), -1, dtype=np.int64)
    for s in range(n_labels):
        if counts[s]:
            mat[s] = gate[labels == s].mean(axis=0)
            k = min(2, n)
            top2[s, :k] = np.argsort(-mat[s], kind="stable")[:k]
    return mat, counts, top2


def dominant_experts(top2: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """From ``top2`` (L, 2) of :func:`activation_matrix`: ((n,) bool, expert leads some label;
    (n,) bool, expert is one of some label's two most active, table S1's highlight)."""
    lead = np.zeros(n, dtype=bool)
    both = np.zeros(n, dtype=bool)
    first = top2[:, 0][top2[:, 0] >= 0]
    lead[first] = True
    both[top2[top2 >= 0]] = True
    return lead, both


def disturbance_window(traces: Traces, before_s: float = 1.0, after_s: float = 2.0) -> np.ndarray:
    """Step indices around the first push of the traces (same episode only); empty if none."""
    hit = np.flatnonzero(traces.disturbance)
    if hit.size == 0:
        return np.zeros(0, dtype=np.int64)
    t0 = int(hit[0])
    ep = traces.episode[t0]
    lo = max(0, t0 - int(round(before_s * traces.policy_hz)))
    hi = min(len(traces), t0 + int(round(after_s * traces.policy_hz)) + 1)
    idx = np.arange(lo, hi)
    return idx[traces.episode[idx] == ep]


def compute(traces: Traces, outputs: PolicyOutputs) -> dict[str, Any]:
    """Every number the gating figures plot, as the nested dict written to ``gating.h5``."""
    assert outputs.gate is not None and outputs.experts is not None
    gate = outputs.gate
    labels = traces.skills()
    mat, counts, top2 = activation_matrix(gate, labels, len(S.SKILLS))
    n = gate.shape[1]
    modes = S.modes_of(labels)
    mmat, _, mtop2 = activation_matrix(gate, modes, len(S.MODES))
    group = np.zeros((len(traces), len(S.MODES)))
    for m in range(len(S.MODES)):
        sel = mtop2[m][mtop2[m] >= 0]
        group[:, m] = gate[:, sel].sum(axis=1) if sel.size else np.nan
    segs = S.segments(modes, traces.episode)
    t = traces.global_time()
    win = disturbance_window(traces)
    dt = np.zeros(0)
    phase = np.zeros(0, dtype=np.int8)
    if win.size:
        onset = int(np.flatnonzero(traces.disturbance)[0])
        dt = (win - onset) / traces.policy_hz
        after = win > np.flatnonzero(traces.disturbance[: win[-1] + 1])[-1]
        phase = np.where(traces.disturbance[win], 1, np.where(after, 2, 0)).astype(np.int8)
    return {
        "skills": {"names": list(S.SKILLS), "label": labels, "counts": counts},
        "activation": dict(
            zip(("matrix", "top2", "dominant", "in_top2"), (mat, top2, *dominant_experts(top2, n)))
        ),
        "timeseries": {
            "time_s": t,
            "episode": traces.episode.astype(np.int64),
            "gate": gate,
            "mode": modes,
            "boundaries_s": t[segs[1:, 0]] if len(segs) > 1 else np.zeros(0),
        },
        "modes": {
            "names": list(S.MODES),
            "segments": segs,
            "top2": mtop2,
            "group_sum": group,
        },
        "disturbance": {
            "time_s": dt,
            "phase": phase,
            "phase_names": list(PHASES),
            "expert_actions": outputs.experts[:, win],
            "synthesised_action": outputs.synthesised[win],
            "joint_names": list(robot.JOINT_NAMES),
        },
    }


# ----------------------------------------------------------------------------------- plots
MODE_COLOURS = ("#b5651d", "#7f7f7f", "#1f77b4", "#2ca02c")


def plot_matrix(data: dict[str, Any], path: Path) -> Path:
    plt = pyplot()

    mat = data["activation"]["matrix"]
    top2 = data["activation"]["top2"]
    counts = data["skills"]["counts"]
    n = mat.shape[1]
    fig, ax = plt.subplots(figsize=(1.0 + 0.7 * n, 5.0))
    im = ax.imshow(np.nan_to_num(mat, nan=0.0), cmap="viridis", vmin=0.0, aspect="auto")
    for s in range(mat.shape[0]):
        for e in top2[s]:
            if e >= 0:
                ax.plot(e, s, "o", color="white", ms=6, mec="black")
    rows = [f"{r} {name.replace('_', ' ')} ({c})" for r, name, c in zip(S.ROMAN, S.SKILLS, counts)]
    ax.set_yticks(range(len(rows)), rows)
    ax.set_xticks(range(n), [str(i) for i in range(n)])
    ax.set_xlabel("expert")
    ax.set_title("mean gate weight per motor skill (dots: top two, table S1)")
    fig.colorbar(im, ax=ax, label="mean weight")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _mode_spans(ax: Any, data: dict[str, Any]) -> None:
    t = data["timeseries"]["time_s"]
    dt = t[1] - t[0] if len(t) > 1 else 0.04
    for start, stop, mode in data["modes"]["segments"]:
        ax.axvspan(t[start], t[stop - 1] + dt, color=MODE_COLOURS[mode], alpha=0.12, lw=0)


def plot_timeseries(data: dict[str, Any], path: Path) -> Path:
    from matplotlib.patches import Patch

    plt = pyplot()

    ts, modes = data["timeseries"], data["modes"]
    t, gate = ts["time_s"], ts["gate"]
    fig, axes = plt.subplots(2, 1, figsize=(12, 6.5), sharex=True)
    ax = axes[0]
    _mode_spans(ax, data)
    for n in range(gate.shape[1]):
        ax.plot(t, gate[:, n], lw=0.9, label=f"expert {n}")
    for b in ts["boundaries_s"]:
        ax.axvline(b, color="k", lw=0.3, alpha=0.4)
    ax.set_ylabel("gate weight")
    ax.set_ylim(0, 1)
    ax.legend(ncol=min(8, gate.shape[1]), fontsize=7, loc="upper right")
    ax.set_title("expert weights over time, shaded by locomotion mode (fig. S12)")
    ax = axes[1]
    _mode_spans(ax, data)
    for m, name in enumerate(modes["names"]):
        top = [int(e) for e in modes["top2"][m] if e >= 0]
        if top:
            ax.plot(
                t,
                modes["group_sum"][:, m],
                color=MODE_COLOURS[m],
                lw=1.0,
                label=f"{name}: experts {'+'.join(map(str, top))}",
            )
    ax.set_ylabel("summed weight")
    ax.set_xlabel("time (s)")
    handles, labels = ax.get_legend_handles_labels()
    handles += [Patch(color=c, alpha=0.3) for c in MODE_COLOURS]
    labels += [f"mode: {m}" for m in modes["names"]]
    ax.legend(handles, labels, fontsize=7, ncol=2, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_disturbance(data: dict[str, Any], path: Path) -> Path | None:
    plt = pyplot()

    d = data["disturbance"]
    t, ex, syn = d["time_s"], d["expert_actions"], d["synthesised_action"]
    if len(t) == 0:
        return None
    colours = ("#2ca02c", "#d62728", "#ffbf00")
    step = float(t[1] - t[0]) if len(t) > 1 else 0.04
    fig, axes = plt.subplots(4, 3, figsize=(12, 9), sharex=True)
    for j, ax in enumerate(axes.flat):
        for ph in range(3):
            sel = d["phase"] == ph
            if sel.any():
                ax.axvspan(t[sel].min(), t[sel].max() + step, ymin=0.95, color=colours[ph])
        for n in range(ex.shape[0]):
            ax.plot(t, ex[n, :, j], lw=0.8, alpha=0.35)
        ax.plot(t, syn[:, j], color="#1f3fbf", lw=1.6)
        ax.set_title(d["joint_names"][j], fontsize=8)
        ax.set_ylim(-1.05, 1.15)
    for ax in axes[-1]:
        ax.set_xlabel("time from push (s)")
    fig.suptitle(
        "experts' own actions (faint) and the synthesised action (blue) through a push "
        "(fig. S21; bars: before / impact / recovery)"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write(
    data: dict[str, Any], out_dir: Path, config: dict[str, Any], plots: bool = True
) -> list[Path]:
    """``gating.h5`` and, with ``plots``, ``gating_matrix.png``, ``gating_timeseries.png`` and
    ``gating_disturbance.png`` (when the traces hold a push)."""
    out_dir = Path(out_dir)
    paths = [write_h5(out_dir / "gating.h5", "gating", data, SCHEMA, config)]
    if plots:
        paths.append(plot_matrix(data, out_dir / "gating_matrix.png"))
        paths.append(plot_timeseries(data, out_dir / "gating_timeseries.png"))
        p = plot_disturbance(data, out_dir / "gating_disturbance.png")
        if p is not None:
            paths.append(p)
    return paths


def analyze(
    run_or_policy: Any,
    out_dir: Path | None = None,
    scenario: Any = None,
    traces_file: Path | None = None,
    plots: bool = True,
    progress: Progress | None = None,
) -> list[Path]:
    """Roll out (or read ``traces_file``), compute and write ``gating.h5`` and its figures."""
    from melacli.analysis import rollout as R

    src = R.load_source(run_or_policy)
    R.require_gated(src, "analyze gating")
    src, traces = R.collect(src, scenario, traces_file, progress)
    outputs = R.traced_outputs(src, traces)
    cfg = R.analysis_config("gating", src, traces, scenario, traces_file, outputs.notes)
    return write(compute(traces, outputs), Path(out_dir or R.default_out_dir(src)), cfg, plots)
