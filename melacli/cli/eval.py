"""The ``mela eval`` command: parse, call :func:`melacli.eval.runner.evaluate`, print the tables.

Registered by ``melacli.cli`` with ``cli_eval.register(app)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from melacli.cli.console import console, table
from melacli.cli.support import user_errors

ROWS: tuple[tuple[str, str], ...] = (
    ("falls", "falls (count)"),
    ("restore_s", "time to restore posture (s)"),
    ("resume_s", "time to resume trotting (s)"),
    ("forward_speed_m_s", "forward speed (m/s)"),
    ("yaw_rate_rad_s", "|yaw rate| (rad/s)"),
    ("heading_error_deg", "heading error to target (deg)"),
    ("distance_error_m", "distance to target (m)"),
    ("peak_roll_deg", "peak |roll| (deg)"),
    ("peak_pitch_deg", "peak |pitch| (deg)"),
    ("torque_saturation", "torque-saturation share"),
    ("return", "return"),
)
"""Metrics shown in every scenario table, in order (scenario extras follow)."""

SKIP = {"disturbance_s", "diverged", "ends_upright"}


def _cell(v: Any) -> str:
    return "-" if v is None else f"{v:.3g}"


def scenario_table(name: str, s: dict[str, Any]) -> Any:
    """A rich table of one scenario's summary entry."""
    lo, hi = s["success_ci95"]
    rate = s["success_rate"] or 0.0
    rows: list[tuple[str, str, str, str, str, str]] = [
        (
            "success",
            f"{s['successes']}/{s['episodes']} = {rate:.0%}",
            f"95% CI [{lo:.0%}, {hi:.0%}]",
            "",
            "",
            str(s["episodes"]),
        )
    ]
    metrics = s["metrics"]
    order = [k for k, _ in ROWS] + sorted(k for k in metrics if k not in dict(ROWS))
    labels = dict(ROWS)
    for key in order:
        if key in SKIP or key not in metrics:
            continue
        m = metrics[key]
        disturbed = bool(metrics.get("disturbance_s", {}).get("n"))
        if not m["n"] and not (disturbed and key in ("restore_s", "resume_s")):
            continue  # "-" with n 0 below: a disturbance happened but no recovery
        label = labels.get(key, key)
        if key == "falls":
            label = f"falls (total {m.get('total', 0)})"
        rows.append((label, *(_cell(m[k]) for k in ("mean", "std", "min", "max")), str(m["n"])))
    title = f"{name}: {s['description']}"
    return table(title, ["metric", "mean", "std", "min", "max", "n"], rows)


def register(app: typer.Typer) -> None:
    """Add the ``eval`` command to ``app``."""

    @app.command("eval")
    @user_errors
    def eval_cmd(
        scenario: Annotated[
            str, typer.Option(help="scenario name or all (see the list in the error message)")
        ],
        policy: Annotated[
            str, typer.Option(help="run folder, policy.pt, exported .onnx/.npz, or baseline")
        ],
        episodes: Annotated[int, typer.Option(min=1, help="episodes per scenario")] = 10,
        workers: Annotated[int, typer.Option(min=1, help="worker processes")] = 1,
        seed: Annotated[int, typer.Option(help="base seed (episode i: SeedSequence(seed, i))")] = 0,
        set_: Annotated[
            list[str] | None,
            typer.Option("--set", help="scenario parameter key=value (repeatable)"),
        ] = None,
        out: Annotated[
            Path | None, typer.Option(help="output folder (default evals/<scenario>-<time>)")
        ] = None,
        video: Annotated[
            bool, typer.Option("--video", help="render the first episode of each scenario")
        ] = False,
    ) -> None:
        """Evaluate a policy on the paper's test scenarios: success, recovery times, traces."""
        from melacli.render import ensure_headless_gl

        ensure_headless_gl()
        from rich.progress import Progress

        from melacli.eval.runner import evaluate

        with Progress(console=console, transient=True) as prog:
            task = prog.add_task("episodes", total=None)

            def update(done: int, total: int) -> None:
                prog.update(task, completed=done, total=total)

            res = evaluate(
                scenario, policy, episodes, workers, seed, set_ or [], out, video, update
            )
        for name, s in res.summary["scenarios"].items():
            console.print(scenario_table(name, s))
            console.print(f"  success rule: {s['success_rule']}", highlight=False)
        console.print(f"wrote {res.summary_path} and {res.traces_path}")
        for v in res.videos:
            console.print(f"wrote {v}")
