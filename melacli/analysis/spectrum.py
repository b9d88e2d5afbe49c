"""``mela analyze spectrum``: normalised power spectrum of the joint motions (fig. S24).

Three signals per joint, each at the policy rate: the policy's raw joint references
(``action``, mapped to rad), the filtered references sent to the PD servo (``reference``, what
the paper's fig. S24 shows) and the measured joint positions (``joint_pos``). Per episode the
mean (DC component) is removed and Welch's method (Hann window, ``nperseg`` steps) estimates the
one-sided power spectral density; episodes are averaged weighted by their length. Works for any
policy (expert, MELA, MoE). Output ``spectrum.h5`` (layout ``SCHEMA``) and ``spectrum.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from melacli.analysis import pyplot
from melacli.analysis.h5 import write_h5
from melacli.analysis.rollout import Traces
from melacli.env import robot

SIGNALS = ("action", "reference", "joint_pos")
MIN_EPISODE_STEPS = 16
"""Episodes shorter than this are left out of the spectrum."""

SCHEMA: dict[str, str] = {
    "freq_hz": "(F,) Hz, 0 .. policy_hz / 2",
    "joint_names": "(12,) str",
    "filter/gain": "(F,) |H(f)| of the first-order Butterworth action filter",
    "summary/signals": "(3,) str signal names, rows of the summary arrays",
    "summary/dominant_hz": "(3, 12) Hz frequency of the largest non-DC PSD bin",
    "summary/share_below_1hz": "(3, 12) share of the non-DC power below 1 Hz",
    "summary/share_below_cutoff": "(3, 12) share of the non-DC power below the filter cut-off",
    **{
        f"{s}/psd": f"(12, F) rad^2/Hz PSD of {s}, DC removed; NaN if not recorded" for s in SIGNALS
    },
    **{
        f"{s}/psd_normalised": f"(12, F) PSD of {s} divided by its largest non-DC bin per joint"
        for s in SIGNALS
    },
}


def welch_psd(
    x: np.ndarray, episode: np.ndarray, fs: float, nperseg: int = 128
) -> tuple[np.ndarray, np.ndarray]:
    """(T, J) signal split by ``episode`` -> ``(freq (F,), psd (J, F))``, length-weighted mean.

    All-NaN input gives a NaN PSD; the DC component is removed per episode (``detrend``).
    """
    eps = [np.flatnonzero(episode == e) for e in np.unique(episode)]
    eps = [i for i in eps if len(i) >= MIN_EPISODE_STEPS and np.isfinite(x[i]).all()]
    n = int(min([nperseg, *[len(i) for i in eps]])) if eps else nperseg
    freq = np.fft.rfftfreq(n, 1.0 / fs)
    if not eps:
        return freq, np.full((x.shape[1], len(freq)), np.nan)
    acc = np.zeros((x.shape[1], len(freq)))
    w = 0
    for i in eps:
        _, p = signal.welch(x[i].T, fs=fs, nperseg=n, detrend="constant", axis=-1)
        acc += p * len(i)
        w += len(i)
    return freq, acc / w


def _shares(freq: np.ndarray, psd: np.ndarray, below: float) -> np.ndarray:
    p = psd[:, 1:]
    tot = p.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return p[:, freq[1:] < below].sum(axis=1) / tot


def compute(
    traces: Traces, cutoff_hz: float, nperseg: int = 128, action_map: Any = None
) -> dict[str, Any]:
    """Every number the spectrum figure plots, as the nested dict written to ``spectrum.h5``.

    ``action_map``: the policy's :class:`~melacli.env.control.ActionMap` (actions -> rad);
    None is the joint-range mapping."""
    fs = traces.policy_hz
    to_ref = robot.action_to_reference if action_map is None else action_map.to_reference
    series = {
        "action": to_ref(np.nan_to_num(traces.action, nan=0.0))
        if np.isfinite(traces.action).all()
        else traces.action,
        "reference": traces.reference,
        "joint_pos": traces.joint_pos,
    }
    data: dict[str, Any] = {}
    summary = {"dominant_hz": [], "share_below_1hz": [], "share_below_cutoff": []}
    freq = np.zeros(0)
    for name in SIGNALS:
        freq, psd = welch_psd(np.asarray(series[name], np.float64), traces.episode, fs, nperseg)
        peak = psd[:, 1:].max(axis=1, keepdims=True) if psd.shape[1] > 1 else np.ones((12, 1))
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = psd / peak
        norm[:, 0] = 0.0
        data[name] = {"psd": psd, "psd_normalised": norm}
        dom = np.full(psd.shape[0], np.nan)
        ok = np.isfinite(psd).all(axis=1)
        dom[ok] = freq[1:][np.argmax(psd[ok, 1:], axis=1)] if psd.shape[1] > 1 else np.nan
        summary["dominant_hz"].append(dom)
        summary["share_below_1hz"].append(_shares(freq, psd, 1.0))
        summary["share_below_cutoff"].append(_shares(freq, psd, cutoff_hz))
    b, a = signal.butter(1, cutoff_hz, btype="low", fs=fs)
    _, h = signal.freqz(b, a, worN=freq, fs=fs)
    data |= {
        "freq_hz": freq,
        "joint_names": list(robot.JOINT_NAMES),
        "filter": {"gain": np.abs(h)},
        "summary": {"signals": list(SIGNALS), **{k: np.stack(v) for k, v in summary.items()}},
    }
    return data


def plot(data: dict[str, Any], path: Path, cutoff_hz: float, gait_hz: float | None) -> Path:
    plt = pyplot()
    f = data["freq_hz"]
    fig, axes = plt.subplots(1, len(SIGNALS), figsize=(15, 4.5), sharey=True)
    for ax, name in zip(axes, SIGNALS):
        norm = data[name]["psd_normalised"]
        for j in range(norm.shape[0]):
            ax.plot(f[1:], norm[j, 1:], lw=0.8, alpha=0.7, label=data["joint_names"][j])
        ax.plot(f[1:], data["filter"]["gain"][1:], "k--", lw=1.0, label="filter |H(f)|")
        ax.axvline(cutoff_hz, color="k", lw=0.5, ls=":")
        if gait_hz:
            ax.axvline(gait_hz, color="tab:red", lw=0.5, ls=":")
        ax.set_xscale("log")
        ax.set_xlabel("frequency (Hz)")
        ax.set_title(f"{name.replace('_', ' ')} (DC removed)", fontsize=10)
    axes[0].set_ylabel("normalised power")
    axes[-1].legend(fontsize=6, ncol=2)
    fig.suptitle(
        f"normalised power spectra (fig. S24); dotted: filter cut-off {cutoff_hz:g} Hz"
        + (f", gait {gait_hz:.2f} Hz" if gait_hz else "")
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write(
    data: dict[str, Any],
    out_dir: Path,
    config: dict[str, Any],
    cutoff_hz: float,
    gait_hz: float | None,
    plots: bool = True,
) -> list[Path]:
    """``spectrum.h5`` and, with ``plots``, ``spectrum.png``."""
    attrs = {"filter_cutoff_hz": cutoff_hz, "gait_hz": gait_hz or np.nan}
    paths = [write_h5(Path(out_dir) / "spectrum.h5", "spectrum", data, SCHEMA, config, attrs)]
    if plots:
        paths.append(plot(data, Path(out_dir) / "spectrum.png", cutoff_hz, gait_hz))
    return paths


def analyze(
    run_or_policy: Any,
    out_dir: Path | None = None,
    scenario: Any = None,
    traces_file: Path | None = None,
    nperseg: int = 128,
    plots: bool = True,
    progress: Any = None,
) -> list[Path]:
    """Roll out (or read ``traces_file``), compute and write ``spectrum.h5`` and the figure."""
    from melacli.analysis import rollout as R
    from melacli.env.locomotion import make_config

    src = R.load_source(run_or_policy)
    src, traces = R.collect(src, scenario, traces_file, progress)
    env_cfg = make_config(src.task, src.env_config)
    cutoff = float(env_cfg.filter_cutoff_hz)
    gait_hz = 1.0 / env_cfg.gait.period_s
    cfg = R.analysis_config("spectrum", src, traces, scenario, traces_file)
    cfg["spectrum"] = {"nperseg": nperseg, "filter_enabled": env_cfg.filter_enabled}
    data = compute(traces, cutoff, nperseg, action_map=src.action_map)
    out = Path(out_dir or R.default_out_dir(src))
    return write(data, out, cfg, cutoff, gait_hz, plots)
