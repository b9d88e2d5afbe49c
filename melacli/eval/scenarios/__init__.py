"""The paper's test scenarios: a registry of named, parameterised scenarios for ``mela eval``.

- :mod:`~melacli.eval.scenarios.base`: the conventions, the shared params models and
  :class:`~melacli.eval.scenarios.base.Scenario`;
- :mod:`~melacli.eval.scenarios.locomotion`: flat trotting, the disturbance base, steering on
  the spot, target following, variable speed;
- :mod:`~melacli.eval.scenarios.terrain`: gravel, inclined slabs, seesaw, hillside, rough planks;
- :mod:`~melacli.eval.scenarios.robustness`: mass, motor failure, slippery floor, box impact,
  cliff, push;
- :mod:`~melacli.eval.scenarios.fall_poses`: fall recovery from the nine poses;
- this module: the registry (:data:`SCENARIOS`, :func:`get_scenario`, :func:`select`).

May import :mod:`melacli.config`, :mod:`melacli.errors`, :mod:`melacli.env` and
:mod:`melacli.eval.metrics`; nothing else of melacli.
"""

from __future__ import annotations

from collections.abc import Sequence

from melacli.errors import MelaError
from melacli.eval.scenarios.base import TRUNK_GEOM, Scenario, ScenarioParams
from melacli.eval.scenarios.fall_poses import FallPoses
from melacli.eval.scenarios.locomotion import (
    GoalReaching,
    LocomotionScenario,
    SteeringCommand,
    SteeringOnSpot,
    TargetFollowing,
    VariableSpeed,
)
from melacli.eval.scenarios.robustness import (
    BoxImpact,
    Cliff,
    Mass,
    MotorFailure,
    Push,
    Slippery,
)
from melacli.eval.scenarios.terrain import Gravel, Hillside, InclinedSlabs, RoughPlanks, Seesaw

__all__ = ["SCENARIOS", "TRUNK_GEOM", "Scenario", "ScenarioParams", "get_scenario", "select"]


# ----------------------------------------------------------------------------------- registry
def _registry() -> dict[str, Scenario]:
    items: list[Scenario] = [
        LocomotionScenario("flat", "nominal trotting on flat ground"),
        FallPoses("fall-poses", "fall recovery from the nine poses of fig. S26"),
        SteeringOnSpot("steering-on-spot", "target to the left, then to the right (fig. S4A)"),
        SteeringCommand(
            "steering-command",
            "target held to the robot's left, then right: the real robot's test (Fig. 5B, S6)",
        ),
        TargetFollowing("target-following", "note S3: straight target, then sinusoidal (40 s)"),
        VariableSpeed("variable-speed", "target speed changes every 5 s (fig. S5)"),
        GoalReaching("goal-reaching", "walk to a fixed goal 4 m away at any bearing (fig. S27)"),
        Gravel("gravel", "free cubes of 0.02, 0.035, 0.05 m (fig. S14A)"),
        InclinedSlabs("inclined-slabs", "0.4 x 0.4 x 0.2 m slabs, random orientations (S14B)"),
        Seesaw("seesaw", "seesaw tipping up to 10 deg (fig. S14C)"),
        Hillside(
            "hillside", "a fixed 10 deg slope with the seesaw's 4.9 cm edge (--set slope_deg=5)"
        ),
        RoughPlanks("rough-planks", "free 2.5 kg planks 1.2 x 0.12 x 0.02 m (fig. S14D)"),
        Mass("mass", "robot mass scaled (--set scale=1.4)"),
    ]
    for pct in (60, 70, 75, 125, 130, 140):
        items.append(
            Mass(f"mass-{pct}", f"robot mass {pct} % of 40 kg (fig. S15)", scale=pct / 100)
        )
    items += [
        MotorFailure("motor-failure-front", "front legs zero torque for 1 s (fig. S15C)"),
        MotorFailure(
            "motor-failure-rear", "rear legs zero torque for 1 s (fig. S15D)", legs="rear"
        ),
        Slippery("slippery", "floor friction 0.1 (fig. S4C)"),
        BoxImpact("box-impact", "20 kg box hits the trunk at 8 m/s (fig. S4D)"),
        Push(
            "push", "200 N on the trunk for 0.2 s, sideways (--set direction=front, turning=true)"
        ),
        Cliff("cliff", "trot off a 1 m drop (fig. S4E)"),
    ]
    return {s.name: s for s in items}


SCENARIOS: dict[str, Scenario] = _registry()
"""Every scenario by name (the CLI's choices)."""


def get_scenario(name: str) -> Scenario:
    """Look a scenario up; unknown names raise a one-line error listing the choices."""
    if name not in SCENARIOS:
        raise MelaError(
            f"--scenario: '{name}' unknown; choose all or one of {', '.join(SCENARIOS)}"
        )
    return SCENARIOS[name]


def select(name: str, overrides: Sequence[str] = ()) -> list[tuple[Scenario, ScenarioParams]]:
    """Scenarios and their params for ``--scenario NAME|A,B,...|all`` and ``--set`` overrides.

    With ``all`` or a comma-separated list, each override applies to the chosen scenarios that
    have that parameter; a key that none of them has is an error.
    """
    if name != "all" and "," not in name:
        s = get_scenario(name)
        return [(s, s.params(overrides))]
    if name == "all":
        chosen = list(SCENARIOS.values())
    else:
        names = [n.strip() for n in name.split(",") if n.strip()]
        chosen = [get_scenario(n) for n in dict.fromkeys(names)]
    keys = {o.split("=", 1)[0].strip().split(".")[0] for o in overrides}
    known = {k for s in chosen for k in s.param_names()}
    for k in sorted(keys - known):
        raise MelaError(
            f"--set {k}: no chosen scenario has this parameter; valid: {', '.join(sorted(known))}"
        )
    out = []
    for s in chosen:
        mine = [o for o in overrides if o.split("=", 1)[0].strip().split(".")[0] in s.param_names()]
        out.append((s, s.params(mine)))
    return out
