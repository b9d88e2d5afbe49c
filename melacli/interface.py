"""The interface record of a policy file, and the readers of what a policy observed.

:func:`describe_interface` writes what a controller needs to drive a policy with nothing else:
the observation layout and what each entry means (the velocity frame, the goal cap, trotting's
goal), the action bounds and their mapping, the filter, rates and PD gains. It goes into every
run folder's ``meta.json``, every policy file's meta (:func:`make_meta`) and every export's
sidecar. The ``policy_*`` readers take it back from a policy file's blob, falling back on its
config for files written before a key existed.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from melacli import __version__
from melacli.env import layout, robot


def describe_interface(
    env_cfg: dict[str, Any], actor_spec: dict[str, Any] | None = None
) -> dict[str, Any]:
    """Observation layout, action bounds, filter and rates: what a controller needs.

    ``actor_spec`` (a :func:`melacli.nets.build_actor` spec) gives the observation entries its
    experts and gate read; without it, the paper's (entries 0-22 and ``layout.GATE_INDEX``)."""
    spec = actor_spec or {}
    from melacli.env.control import ActionMap

    amap = ActionMap.from_config(env_cfg.get("action", {"mapping": "joint-range"}))
    return {
        "observation": {
            "dim": layout.OBS_DIM,
            "fields": {k: [s.start, s.stop] for k, s in layout.FIELDS.items()},
            "names": layout.field_names(),
            "expert_input": list(spec.get("expert_index", range(layout.EXPERT_DIM))),
            "gate_input": list(spec.get("gate_index", layout.GATE_INDEX.tolist())),
            "lin_vel_frame": env_cfg.get("lin_vel_frame", "heading"),
            # a goal farther than this is observed this far in its direction (m; 0: as it is)
            "goal_obs_max_m": float(env_cfg.get("goal_obs_max_m", 0.0)),
            # trotting's goal ahead along the desired heading (m; env.trot_goal_m), 0: none
            "trot_goal_m": (
                float(env_cfg.get("trot_goal_m", 0.0)) if env_cfg.get("task") == "trotting" else 0.0
            ),
        },
        "action": {
            "dim": layout.ACT_DIM,
            "joints": list(robot.JOINT_NAMES),
            "low_rad": amap.low.tolist(),
            "high_rad": amap.high.tolist(),
            "mapping": "q_ref = low + (a + 1) / 2 * (high - low), a = tanh(mean) in [-1, 1]",
            "kind": amap.mapping,
        },
        "control": {
            "policy_hz": env_cfg.get("policy_hz"),
            "physics_dt_s": env_cfg.get("physics_dt"),
            "filter": {
                "type": "butterworth",
                "order": 1,
                "cutoff_hz": env_cfg.get("filter_cutoff_hz"),
                "enabled": env_cfg.get("filter_enabled"),
            },
            "speed_limit_rad_s": env_cfg.get("speed_limit"),
            "pd": {"kp": robot.KP, "kd": robot.KD},
        },
    }


def make_meta(kind: str, stage: str, config: dict[str, Any], actor_spec: dict[str, Any]) -> dict:
    return {
        "kind": kind,
        "stage": stage,
        "task": config["env"]["task"],
        "mela_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "actor": actor_spec,
        **describe_interface(config["env"], actor_spec),
    }


def policy_action_map(blob: dict[str, Any]) -> Any:
    """The action map of a policy file's blob: its meta's bounds, else its config's mapping
    (upgraded: files from before the key existed used the joint-range mapping)."""
    from melacli.env.config import upgrade_env_dict
    from melacli.env.control import ActionMap

    act = (blob.get("meta") or {}).get("action") or {}
    if "low_rad" in act and "high_rad" in act:
        return ActionMap.from_bounds(
            act["low_rad"], act["high_rad"], str(act.get("kind", "custom"))
        )
    env = upgrade_env_dict(dict((blob.get("config") or {}).get("env") or {}))
    return ActionMap.from_config(env["action"])


def _observed(blob: dict[str, Any], key: str, from_env: Callable[[dict[str, Any]], Any]) -> Any:
    """``key`` of a policy file's observation record (``meta.observation``), else what
    ``from_env`` reads off its config's env section (files from before the key)."""
    obs = (blob.get("meta") or {}).get("observation") or {}
    if key in obs:
        return obs[key]
    return from_env((blob.get("config") or {}).get("env") or {})


def policy_lin_vel_frame(blob: dict[str, Any]) -> str:
    """The frame a policy observed its base velocity in (``env.lin_vel_frame``): its meta's
    observation record, else its config (files from before the key: the heading frame)."""
    return str(_observed(blob, "lin_vel_frame", lambda env: env.get("lin_vel_frame", "heading")))


def policy_goal_obs_max(blob: dict[str, Any]) -> float:
    """How far away a policy is shown its goal at most (m; ``env.goal_obs_max_m``): its meta's
    observation record, else its config; 0 (the goal as it is) for files from before the key."""
    return float(_observed(blob, "goal_obs_max_m", lambda env: env.get("goal_obs_max_m", 0.0)))


def policy_trot_goal(blob: dict[str, Any]) -> float:
    """How far ahead along the desired heading a trotting policy saw its goal (m;
    ``env.trot_goal_m``); 0 for every other policy and for files from before the key."""
    return float(
        _observed(
            blob,
            "trot_goal_m",
            lambda env: env.get("trot_goal_m", 0.0) if env.get("task") == "trotting" else 0.0,
        )
    )
