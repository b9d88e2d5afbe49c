"""How far the reference trot moves when replayed open loop, per forward stride scale.

The reference trot (``melacli.env.gait.ReferenceGait``) is what the trotting expert imitates
and what ``gate_init.stop_copy`` / ``env.gait.spin_stride`` fit a copy or a reward to. This
replays it on the trotting env of a cotrain preset (no policy, the joint targets sent as
actions 0.08 s ahead of the phase, with the env's heading-holding turn, as the imitation fit
does) and prints, per stride scale
and seed, the trunk's displacement along and across its initial heading and its yaw change.

    python benchmarks/reference_drift.py --strides 0 0.12 0.14 0.16 1 --seconds 12

Measured (quick preset, seeds 0-2, 12 s): stride 0 walks back 0.94-1.05 m, 0.14 moves
between 0.02 m back and 0.08 m on, 1 goes 6.5-6.7 m on.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from melacli.env.locomotion import LocomotionEnv
from melacli.train.runconfig import load_run_config

LEAD_S = 0.08
"""The phase lead of the imitation fit's targets (``ImitationConfig.lead_s``)."""


def displacement(
    preset: str, stride: float, seed: int, seconds: float, turn: float = 0.0, spin: float = 0.0
) -> tuple[float, float, float]:
    """(forward m, left m, yaw change deg) of the trunk after ``seconds`` of the reference trot
    at ``stride`` (and ``turn``, ``spin``) from the gait pose, seed ``seed``."""
    cfg = load_run_config("cotrain", preset).env.model_copy(update={"task": "trotting"})
    env = LocomotionEnv("trotting", cfg)
    env.reset(seed=seed, options={"pose": "gait"})
    start, yaw0 = env.physics.base_pos()[:2].copy(), env.physics.yaw()
    for _ in range(round(seconds * cfg.policy_hz)):
        phase = env.phase + LEAD_S / env.gait.period
        q = env.gait.joint_reference(phase, turn + env.reference_turn(), spin, stride)
        action = np.clip(env.action_map.to_action(q), -0.995, 0.995).astype(np.float32)
        _, _, term, trunc, _ = env.step(action)
        if term or trunc:
            break
    d = env.physics.base_pos()[:2] - start
    c, s = math.cos(yaw0), math.sin(yaw0)
    yaw = math.degrees(math.remainder(env.physics.yaw() - yaw0, 2 * math.pi))
    env.close()
    return c * d[0] + s * d[1], -s * d[0] + c * d[1], yaw


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="quick", help="cotrain preset whose env is replayed")
    ap.add_argument("--strides", type=float, nargs="+", default=[0.0, 0.14, 1.0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds 0 .. N-1")
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--turn", type=float, default=0.0, help="differential stride")
    ap.add_argument("--spin", type=float, default=0.0, help="sideways-step turn rate (rad/s)")
    args = ap.parse_args()
    print("stride  seed  forward_m  left_m  yaw_deg")
    for stride in args.strides:
        for seed in range(args.seeds):
            fwd, left, yaw = displacement(
                args.preset, stride, seed, args.seconds, args.turn, args.spin
            )
            print(f"{stride:6.3f}  {seed:4d}  {fwd:9.3f}  {left:6.3f}  {yaw:7.1f}")


if __name__ == "__main__":
    main()
