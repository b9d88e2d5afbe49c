"""``mela env list|watch``: the tasks and their interface; a scripted or given rollout on video."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from melacli.cli.console import console, table
from melacli.cli.support import SetOpt, user_errors
from melacli.errors import MelaError

env_app = typer.Typer(
    help="The robot environments: list them, watch a rollout.", no_args_is_help=True
)


@env_app.command("list")
@user_errors
def env_list() -> None:
    """The tasks with their gymnasium ids, observation and action layouts."""
    from melacli.env import layout, robot
    from melacli.env.tasks import TABLE_S4, TASKS

    rows = []
    for name, spec in TASKS.items():
        terms = ", ".join(k for k, v in TABLE_S4[name].items() if v)
        rows.append((name, spec.env_id, ", ".join(spec.obs_fields), spec.init, terms))
    console.print(
        table("tasks", ["task", "gymnasium id", "observes", "starts", "reward terms"], rows)
    )
    obs_rows = [(f, f"{s.start}:{s.stop}") for f, s in layout.FIELDS.items()]
    console.print(table(f"observation ({layout.OBS_DIM} floats)", ["field", "slice"], obs_rows))
    act_rows = [
        (i, n, float(lo), float(hi))
        for i, (n, lo, hi) in enumerate(zip(robot.JOINT_NAMES, robot.ACTION_LOW, robot.ACTION_HIGH))
    ]
    console.print(
        table("action: [-1, 1] -> joint reference (rad)", ["#", "joint", "low", "high"], act_rows)
    )


@env_app.command("watch")
@user_errors
def env_watch(
    task: Annotated[str, typer.Argument(help="fall-recovery | trotting | target-following")],
    actions: Annotated[
        str, typer.Option(help="stand | reference-gait | random | zero | a .npy file (T, 12)")
    ] = "reference-gait",
    out: Annotated[Path, typer.Option(help="video file (.mp4 or .gif)")] = Path("rollout.mp4"),
    seconds: Annotated[float, typer.Option(min=0.04, help="episode length (s)")] = 5.0,
    seed: Annotated[int, typer.Option(help="seed of the reset and random actions")] = 0,
    pose: Annotated[
        str | None, typer.Option(help="initial pose (gait or a fall pose name)")
    ] = None,
    width: Annotated[int, typer.Option(min=16, max=1920)] = 320,
    height: Annotated[int, typer.Option(min=16, max=1080)] = 240,
    set_: SetOpt = None,
) -> None:
    """Roll out a scripted or given action sequence and write a video, headless."""
    from melacli.config import apply_overrides
    from melacli.render import ensure_headless_gl, write_video

    ensure_headless_gl()
    from melacli.env.tasks import get_task
    from melacli.env.watch import rollout

    get_task(task)
    env_over = apply_overrides({}, set_ or [])
    env_over = env_over.get("env", env_over)
    import mujoco
    from pydantic import ValidationError

    from melacli.config import format_validation_error

    try:
        res = rollout(task, actions, seconds, seed, pose, env_over, True, width, height)
    except ValidationError as e:
        raise MelaError(format_validation_error(e, prefix="env")) from None
    except mujoco.FatalError as e:
        raise MelaError(
            f"rendering: OpenGL failed ({e}); on a headless machine set MUJOCO_GL=egl or osmesa"
        ) from None
    path = write_video(out, res["frames"], res["fps"])
    console.print(
        f"{task}: {res['steps']} steps from '{res['pose']}' ({res['end']}), "
        f"mean reward {res['rewards'].mean():.3f}, final height {res['heights'][-1]:.3f} m"
    )
    console.print(table("mean reward terms", ["term", "value"], sorted(res["terms"].items())))
    console.print(f"wrote {path}")
