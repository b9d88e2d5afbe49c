"""What domain randomisation and the motor envelope cost: env policy steps/s with each on.

Rows (same task, batch size and batch path; every row's envs own their models, so the only
difference is the option): ``nominal``; ``randomize`` (``env.randomize.enabled``: per-episode
model edits with ``mj_setConst``, late actions, observation noise, pushes); ``envelope``
(``env.motor.model = envelope``: ``mj_step`` in chunks of ``update_ms``); both; and ``terrain``
(``env.terrain.enabled``: the training terrain's boxes placed at every reset, in every
collision check, and the rewards' heights from the ground under the robot, by box; the standing
robots do not reach them, so this is their cost alone) and ``terrain, floor heights`` (the same
boxes, heights from the floor: the ground lookup's cost is the difference). Actions are
the nominal stance with noise (sigma 0.05), so robots stand and episodes last ``episode_s``
(resets, where the per-episode draws happen, come as often as in training). Rows are
interleaved within each repeat and the median over repeats is reported with its ratio to
``nominal``. The physics differs between rows (other masses, floors, pushes: other contacts),
so each row also splits its CPU time per env step into ``physics_us`` (inside ``mj_step``, or
the envelope's chunked stepping including its clamp updates) and ``other_us`` (everything else:
the action map, observation, rewards, resets and the randomisation's own work).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from melacli.env import robot
from melacli.env.control import ActionMap
from melacli.env.vector import VectorEnv

ROWS: dict[str, dict[str, Any]] = {
    "nominal": {},
    "randomize": {"randomize": {"enabled": True}},
    "envelope": {"motor": {"model": "envelope"}},
    "randomize + envelope": {"randomize": {"enabled": True}, "motor": {"model": "envelope"}},
    "terrain": {"terrain": {"enabled": True}},
    "terrain, floor heights": {"terrain": {"enabled": True, "heights": "floor"}},
}


def bench_randomize(
    task: str = "trotting",
    n_envs: int = 8,
    repeats: int = 5,
    seconds: float = 1.0,
    episode_s: float = 10.0,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Policy steps/s per row of :data:`ROWS` (median of ``repeats`` interleaved timings of
    about ``seconds`` each); ``ratio`` is a row's rate over ``nominal``'s."""
    rng = np.random.default_rng(seed)
    # the nominal stance plus a little noise: robots stand, so episodes run to their time
    # limit as a trained policy's do (random actions fell within 8 steps: resets everywhere)
    stance = ActionMap.from_config(None).to_action(robot.STANCE)
    actions = (stance + rng.normal(0.0, 0.05, (256, n_envs, 12))).astype(np.float32)
    envs = {
        name: VectorEnv(task, n_envs, {"episode_s": episode_s, **cfg}, seed=seed, share_model=False)
        for name, cfg in ROWS.items()
    }
    rates: dict[str, list[float]] = {name: [] for name in ROWS}
    physics_us: dict[str, list[float]] = {name: [] for name in ROWS}
    other_us: dict[str, list[float]] = {name: [] for name in ROWS}
    try:
        for v in envs.values():
            v.reset()
        for _ in range(repeats):
            for name, v in envs.items():
                k = 0
                v.step(actions[0])  # warm-up
                batch = v._batch
                assert batch is not None
                phys0 = float(batch.mj_step_s.sum())
                c0, t0 = time.process_time(), time.perf_counter()
                while True:
                    v.step(actions[k % len(actions)])
                    k += 1
                    wall = time.perf_counter() - t0
                    if wall >= seconds:
                        break
                cpu = time.process_time() - c0
                phys = float(batch.mj_step_s.sum()) - phys0
                steps = k * n_envs
                rates[name].append(steps / wall)
                physics_us[name].append(phys / steps * 1e6)
                other_us[name].append((cpu - phys) / steps * 1e6)
    finally:
        for v in envs.values():
            v.close()
    base = statistics.median(rates["nominal"])
    base_other = statistics.median(other_us["nominal"])
    rows = []
    for name, r in rates.items():
        med = statistics.median(r)
        other = statistics.median(other_us[name])
        rows.append(
            {
                "name": name,
                "n_envs": n_envs,
                "steps_per_s": round(med, 1),
                "ratio": round(med / base, 3),
                "physics_us": round(statistics.median(physics_us[name]), 1),
                "other_us": round(other, 1),
                "other_ratio": round(other / base_other, 3),
                "spread": round((max(r) - min(r)) / med, 3) if med else 0.0,
            }
        )
    return rows
