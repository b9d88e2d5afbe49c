"""``mela analyze tsne``: t-SNE embeddings of the gate and of the experts' actions (Fig. 4B-E).

- Fig. 4B-C: the gate's outputs (T, N) embedded in 2-D, coloured by the dominant expert
  (argmax) and by the motor skill of the step (:mod:`melacli.analysis.skills`).
- Fig. 4D-E: the actions (12,) of the pre-trained (stage-1), co-trained and synthesised experts
  on the same states, embedded together, during fall recovery (mode fall_recovery) and trotting
  (modes turning and trotting). Each point is one source's action at one step.

openTSNE by default (``method='sklearn'`` uses scikit-learn); seeded; at most ``max_samples``
points per embedding (steps drawn without replacement with the same seed). Output ``tsne.h5``
(layout ``SCHEMA``) and PNG figures.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from melacli.analysis import pyplot
from melacli.analysis import skills as S
from melacli.analysis.h5 import write_h5
from melacli.analysis.rollout import PolicyOutputs, Traces
from melacli.errors import MelaError

METHODS = ("opentsne", "sklearn")
SELECTIONS = {"fall_recovery": (0,), "trotting": (2, 3)}
"""Fig. 4D / 4E: the locomotion modes whose steps each action embedding uses."""

SCHEMA: dict[str, str] = {
    "skills/names": "(8,) str motor skills i-viii",
    "gate/index": "(M,) int step index of every embedded gate output",
    "gate/weights": "(M, N) the embedded gate weights",
    "gate/embedding": "(M, 2) t-SNE coordinates (Fig. 4B-C)",
    "gate/dominant_expert": "(M,) int expert with the largest weight (Fig. 4B colours)",
    "gate/skill": "(M,) int8 motor skill of the step (Fig. 4C colours)",
    "actions/source_names": "(S,) str pre-trained experts, co-trained experts 0..N-1, synthesised",
    "actions/fall_recovery/index": "(K,) int step index of each embedded action",
    "actions/fall_recovery/source": "(K,) int source of each action (actions/source_names)",
    "actions/fall_recovery/embedding": "(K, 2) t-SNE coordinates (Fig. 4D)",
    "actions/trotting/index": "(K,) int step index of each embedded action",
    "actions/trotting/source": "(K,) int source of each action (actions/source_names)",
    "actions/trotting/embedding": "(K, 2) t-SNE coordinates (Fig. 4E)",
}

Progress = Callable[[str, int, int], None]


@dataclass
class TsneOptions:
    method: str = "opentsne"
    max_samples: int = 5000
    perplexity: float = 30.0
    seed: int = 0
    n_jobs: int = 1
    n_iter: int = 500
    early_exaggeration_iter: int = 250


def embed(
    x: np.ndarray, opts: TsneOptions, progress: Progress | None = None, label: str = "t-SNE"
) -> np.ndarray:
    """(M, D) -> (M, 2) t-SNE coordinates, seeded; perplexity is lowered for small M."""
    x = np.asarray(x, np.float64)
    m = len(x)
    if m < 4:
        return np.zeros((m, 2))
    perp = float(min(opts.perplexity, max(1.0, (m - 1) / 3.0 - 1.0)))
    total = opts.early_exaggeration_iter + opts.n_iter
    if opts.method == "opentsne":
        try:
            from openTSNE import TSNE
        except ImportError:
            raise MelaError(
                "--method opentsne: openTSNE is not installed (pip install "
                "'mela[analysis]'), or use --method sklearn"
            ) from None
        step, done = 25, [0]

        def cb(iteration: int, error: float, embedding: Any) -> bool:
            done[0] = min(total, done[0] + step)
            if progress is not None:
                progress(label, done[0], total)
            return False

        tsne = TSNE(
            n_components=2,
            perplexity=perp,
            n_iter=opts.n_iter,
            early_exaggeration_iter=opts.early_exaggeration_iter,
            random_state=opts.seed,
            n_jobs=opts.n_jobs,
            callbacks=cb,
            callbacks_every_iters=step,
            verbose=False,
        )
        y = np.asarray(tsne.fit(x))
    elif opts.method == "sklearn":
        from sklearn.manifold import TSNE as SkTSNE

        if progress is not None:
            progress(label, 0, total)
        y = SkTSNE(2, perplexity=perp, random_state=opts.seed, init="pca").fit_transform(x)
    else:
        raise MelaError(f"--method: '{opts.method}' unknown; choose one of {', '.join(METHODS)}")
    if progress is not None:
        progress(label, total, total)
    return y


def _subsample(idx: np.ndarray, cap: int, rng: np.random.Generator) -> np.ndarray:
    if len(idx) <= cap:
        return idx
    return np.sort(rng.choice(idx, cap, replace=False))


def compute(
    traces: Traces,
    outputs: PolicyOutputs,
    opts: TsneOptions | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Every number the t-SNE figures plot, as the nested dict written to ``tsne.h5``."""
    assert outputs.gate is not None and outputs.experts is not None
    opts = opts or TsneOptions()
    rng = np.random.default_rng(opts.seed)
    labels = traces.skills()
    modes = S.modes_of(labels)
    gi = _subsample(np.arange(len(traces)), opts.max_samples, rng)
    gate = outputs.gate[gi]
    data: dict[str, Any] = {
        "skills": {"names": list(S.SKILLS)},
        "gate": {
            "index": gi,
            "weights": gate,
            "embedding": embed(gate, opts, progress, "t-SNE gate"),
            "dominant_expert": np.argmax(gate, axis=1) if len(gate) else np.zeros(0, np.int64),
            "skill": labels[gi],
        },
    }
    n = outputs.experts.shape[0]
    names = [f"pre-trained {k.replace('_', ' ')}" for k in outputs.pretrained]
    names += [f"expert {i}" for i in range(n)] + ["synthesised"]
    sources = [*outputs.pretrained.values(), *outputs.experts, outputs.synthesised]
    acts: dict[str, Any] = {"source_names": names}
    for sel_name, sel_modes in SELECTIONS.items():
        steps = np.flatnonzero(np.isin(modes, sel_modes))
        steps = _subsample(steps, max(1, opts.max_samples // len(sources)), rng)
        x = np.concatenate([s[steps] for s in sources]) if steps.size else np.zeros((0, 12))
        src = np.repeat(np.arange(len(sources)), steps.size)
        acts[sel_name] = {
            "index": np.tile(steps, len(sources)),
            "source": src,
            "embedding": embed(x, opts, progress, f"t-SNE actions {sel_name}"),
        }
    data["actions"] = acts
    return data


# ----------------------------------------------------------------------------------- plots
def _scatter(ax: Any, y: np.ndarray, c: np.ndarray, names: list[str], title: str) -> None:
    import matplotlib as mpl

    cmap = mpl.colormaps["tab10" if len(names) <= 10 else "tab20"]
    for k, name in enumerate(names):
        sel = c == k
        if sel.any():
            ax.scatter(y[sel, 0], y[sel, 1], s=3, color=cmap(k % cmap.N), label=name, alpha=0.7)
    ax.set_title(title, fontsize=10)
    ax.set_xticks([])
    ax.set_yticks([])
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, markerscale=3, loc="best")


def plot(data: dict[str, Any], out_dir: Path) -> list[Path]:
    plt = pyplot()
    g = data["gate"]
    n = g["weights"].shape[1] if g["weights"].ndim == 2 else 0
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    _scatter(
        axes[0],
        g["embedding"],
        g["dominant_expert"],
        [f"expert {i}" for i in range(n)],
        "gate outputs by dominant expert (Fig. 4B)",
    )
    skill_names = [f"{r} {s.replace('_', ' ')}" for r, s in zip(S.ROMAN, S.SKILLS)]
    _scatter(
        axes[1], g["embedding"], g["skill"], skill_names, "gate outputs by motor skill (Fig. 4C)"
    )
    fig.tight_layout()
    p1 = Path(out_dir) / "tsne_gate.png"
    fig.savefig(p1, dpi=120)
    plt.close(fig)
    a = data["actions"]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.5))
    for ax, key, title in zip(axes, SELECTIONS, ("fall recovery (Fig. 4D)", "trotting (Fig. 4E)")):
        _scatter(
            ax, a[key]["embedding"], a[key]["source"], a["source_names"], f"actions during {title}"
        )
    fig.tight_layout()
    p2 = Path(out_dir) / "tsne_actions.png"
    fig.savefig(p2, dpi=120)
    plt.close(fig)
    return [p1, p2]


def write(
    data: dict[str, Any],
    out_dir: Path,
    config: dict[str, Any],
    opts: TsneOptions,
    plots: bool = True,
) -> list[Path]:
    """``tsne.h5`` and, with ``plots``, ``tsne_gate.png`` and ``tsne_actions.png``."""
    cfg = config | {"tsne": asdict(opts)}
    paths = [write_h5(Path(out_dir) / "tsne.h5", "tsne", data, SCHEMA, cfg)]
    if plots:
        paths += plot(data, out_dir)
    return paths


def analyze(
    run_or_policy: Any,
    out_dir: Path | None = None,
    scenario: Any = None,
    traces_file: Path | None = None,
    opts: TsneOptions | None = None,
    plots: bool = True,
    progress: Progress | None = None,
) -> list[Path]:
    """Roll out (or read ``traces_file``), embed and write ``tsne.h5`` and its figures."""
    from melacli.analysis import rollout as R

    opts = opts or TsneOptions()
    src = R.load_source(run_or_policy)
    R.require_gated(src, "analyze tsne")
    src, traces = R.collect(src, scenario, traces_file, progress)
    outputs = R.traced_outputs(src, traces)
    cfg = R.analysis_config("tsne", src, traces, scenario, traces_file, outputs.notes)
    data = compute(traces, outputs, opts, progress)
    return write(data, Path(out_dir or R.default_out_dir(src)), cfg, opts, plots)
