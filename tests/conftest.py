"""Shared fixtures for the robot and environment tests: short episodes, seeded random actions."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

from melacli.render import ensure_headless_gl

ensure_headless_gl()  # before mujoco is imported: off-screen rendering in tests

import mujoco  # noqa: E402
import pytest  # noqa: E402

from melacli.env import robot  # noqa: E402
from melacli.env.locomotion import LocomotionEnv  # noqa: E402


@pytest.fixture(scope="session")
def scene_model() -> mujoco.MjModel:
    """The compiled scene (read only: do not hand it to an env that changes it)."""
    return mujoco.MjModel.from_xml_path(str(robot.scene_path()))


@pytest.fixture
def make_env() -> Iterator[Callable[..., LocomotionEnv]]:
    """Factory ``make_env(task, **overrides)``: an env with a 1 s episode unless overridden;
    every env made is closed at teardown."""
    made: list[LocomotionEnv] = []

    def _make(task: str, **overrides: Any) -> LocomotionEnv:
        env = LocomotionEnv(task, {"episode_s": 1.0, **overrides})
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()


@pytest.fixture
def one_torch_thread() -> Iterator[None]:
    """Small networks run fastest (and steadiest on a shared 2-core machine) on one thread."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def wide_console(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Rich uses 80 columns off a terminal and ellipsizes table cells; give it room (and put
    torch's thread count back after CLI runs that set it)."""
    import torch

    from melacli.cli import console as con

    monkeypatch.setattr(con.console, "_width", 400)
    monkeypatch.setattr(con.err_console, "_width", 400)
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)
