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
    ("fall_restore_s", "after a fall: time to restore posture (s)"),
    ("fall_resume_s", "after a fall: then time to resume trotting (s)"),
    ("fall_recover_s", "after a fall: time to trotting again (s)"),
    ("falls_recovered", "share of falls recovered"),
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
    rows: list[tuple[str, ...]] = [
        (
            "success",
            f"{s['successes']}/{s['episodes']} = {rate:.0%}",
            f"95% CI [{lo:.0%}, {hi:.0%}]",
            "",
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
        cells = (_cell(m.get(k)) for k in ("mean", "median", "std", "min", "max"))
        rows.append((label, *cells, str(m["n"])))
    title = f"{name}: {s['description']}"
    return table(title, ["metric", "mean", "median", "std", "min", "max", "n"], rows)


DEFAULT_POLICY = "mela"
"""The shipped policy ``mela eval`` uses without ``--policy`` (``melacli/policies/mela.pt``)."""


def comparison_table(name: str, c: dict[str, Any]) -> Any:
    """A rich table of one scenario of a comparison: a column per policy, then per group the
    mean +- sd across its members."""
    labels = list(c["policies"])
    groups = [g for g, v in c["groups"].items() if len(v["members"]) > 1]
    cols = ["metric", *labels, *(f"{g} mean +- sd" for g in groups)]

    def pooled(d: dict[str, Any]) -> str:
        return "-" if d["mean"] is None else f"{d['mean']:.3g} +- {d['sd']:.2g} (n {d['n']})"

    rows = []
    succ = []
    for lab in labels:
        p = c["policies"][lab]
        lo, hi = p["success_ci95"]
        succ.append(f"{p['success_rate']:.0%} [{lo:.0%}, {hi:.0%}]")
    rows.append(
        ["success [95% CI]", *succ, *(pooled(c["groups"][g]["success_rate"]) for g in groups)]
    )
    keys: list[str] = []
    for lab in labels:
        keys += [k for k in c["policies"][lab]["metrics"] if k not in keys]
    labels_of = dict(ROWS)
    order = [k for k, _ in ROWS if k in keys] + sorted(k for k in keys if k not in labels_of)
    for k in order:
        if k in SKIP:
            continue
        vals = [c["policies"][lab]["metrics"].get(k) for lab in labels]
        if all(v is None for v in vals):
            continue
        rows.append(
            [
                labels_of.get(k, k),
                *(_cell(v) for v in vals),
                *(pooled(c["groups"][g]["metrics"][k]) for g in groups),
            ]
        )
    return table(f"{name}: policies side by side", cols, [tuple(r) for r in rows])


def register(app: typer.Typer) -> None:
    """Add the ``eval`` command to ``app``."""

    @app.command("eval")
    @user_errors
    def eval_cmd(
        scenario: Annotated[
            str, typer.Option(help="scenario name, a comma list (flat,target-following) or all")
        ],
        policy: Annotated[
            list[str] | None,
            typer.Option(
                help="run folder, policy.pt, exported .onnx/.npz, a shipped policy's name or "
                "baseline; repeat it to compare policies side by side, or give a quoted "
                "pattern such as 'runs/X/snapshots/*.pt' (default: the shipped "
                f"{DEFAULT_POLICY} policy)"
            ),
        ] = None,
        episodes: Annotated[int, typer.Option(min=1, help="episodes per scenario")] = 10,
        workers: Annotated[
            int, typer.Option(min=1, help="worker processes (--backend ray: local Ray's CPUs)")
        ] = 1,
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
        backend: Annotated[
            str, typer.Option(help="local (process pool) | ray (episodes as Ray tasks)")
        ] = "local",
        address: Annotated[
            str | None,
            typer.Option(envvar="RAY_ADDRESS", help="--backend ray: cluster (default: local Ray)"),
        ] = None,
    ) -> None:
        """Evaluate a policy on the paper's test scenarios: success, recovery times, traces."""
        from melacli.render import ensure_headless_gl

        ensure_headless_gl()
        from rich.progress import Progress

        from melacli.eval.policies import expand_policy_specs
        from melacli.eval.runner import evaluate

        with Progress(console=console, transient=True) as prog:
            task = prog.add_task("episodes", total=None)

            def update(done: int, total: int) -> None:
                prog.update(task, completed=done, total=total)

            policies = expand_policy_specs(policy or [DEFAULT_POLICY])
            ray = {"backend": backend, "address": address}
            if len(policies) > 1:
                from melacli.eval.runner import evaluate_many

                cmp_path, comparison = evaluate_many(
                    scenario, policies, episodes, workers, seed, set_ or [], out, video, update,
                    **ray,
                )  # fmt: skip
            else:
                res = evaluate(
                    scenario, policies[0], episodes, workers, seed, set_ or [], out, video, update,
                    **ray,
                )  # fmt: skip
        if len(policies) > 1:
            for name, c in comparison["scenarios"].items():
                console.print(comparison_table(name, c))
            for name, c in comparison["scenarios"].items():
                p = c["policies"][c["best"][0]]
                rate = f"{p['success_rate'] or 0.0:.0%} of {p['episodes']}"
                console.print(f"most successful on {name} ({rate}): {', '.join(c['best'])}")
            console.print(f"wrote {cmp_path} (each policy's summary and traces beside it)")
            return
        for name, s in res.summary["scenarios"].items():
            console.print(scenario_table(name, s))
            console.print(f"  success rule: {s['success_rule']}", highlight=False)
        console.print(f"wrote {res.summary_path} and {res.traces_path}")
        for v in res.videos:
            console.print(f"wrote {v}")
