"""Action path: the Butterworth filter, the reference rate and speed limit, the torque clamp."""

from __future__ import annotations

import numpy as np
import pytest

from melacli.env import robot
from melacli.env.control import ActionFilter, reference_rate

FS = 25.0  # policy rate (Hz)


def steady_state_gain(filt: ActionFilter, freq_hz: float, n: int = 1000) -> float:
    """Amplitude of the filter's response to a unit sinusoid, fitted on the second half."""
    k = np.arange(n)
    w = 2 * np.pi * freq_hz * k / FS
    filt.reset(np.zeros(filt.dim))
    y = np.array([filt(np.full(filt.dim, np.sin(wk)))[0] for wk in w])
    half = slice(n // 2, n)
    basis = np.stack([np.sin(w[half]), np.cos(w[half])], axis=1)
    coef, *_ = np.linalg.lstsq(basis, y[half], rcond=None)
    return float(np.hypot(*coef))


@pytest.mark.parametrize("cutoff", [5.0, 3.0])
def test_minus_3_db_at_the_cutoff(cutoff: float) -> None:
    f = ActionFilter(cutoff, FS)
    assert f.gain_at(cutoff, FS) == pytest.approx(1 / np.sqrt(2), rel=1e-6)
    assert steady_state_gain(f, cutoff) == pytest.approx(1 / np.sqrt(2), rel=0.02)
    # pass band and stop band: the 1.67 Hz trot passes, the Nyquist rate is removed
    assert f.gain_at(1 / 0.6, FS) > 0.85
    assert f.gain_at(FS / 2 - 1e-6, FS) < 1e-3
    assert steady_state_gain(f, cutoff / 2) > 1 / np.sqrt(2)


def test_measured_peak_amplitude_at_the_cutoff() -> None:
    # plain peak picking (no fit) agrees within a few % at 5 Hz (5 samples per period)
    f = ActionFilter(5.0, FS, dim=1)
    f.reset(np.zeros(1))
    k = np.arange(2000)
    y = np.array([f(np.array([np.sin(2 * np.pi * 5.0 * kk / FS)]))[0] for kk in k])
    peak = np.abs(y[1000:]).max()
    assert peak == pytest.approx(1 / np.sqrt(2), rel=0.05)


def test_dc_gain_is_1() -> None:
    f = ActionFilter(5.0, FS)
    assert f.gain_at(0.0, FS) == pytest.approx(1.0, abs=1e-12)
    assert float(np.sum(f.b) / np.sum(f.a)) == pytest.approx(1.0, abs=1e-12)
    f.reset(np.zeros(12))
    target = np.linspace(-1.0, 2.0, 12)
    for _ in range(200):
        y = f(target)
    np.testing.assert_allclose(y, target, atol=1e-9)


def test_reset_is_a_steady_state() -> None:
    f = ActionFilter(3.0, FS)
    v = np.linspace(0.1, 1.2, 12)
    f.reset(v)
    np.testing.assert_allclose(f(v), v, atol=1e-12)
    x, y = f.state()
    np.testing.assert_allclose(x, v)
    np.testing.assert_allclose(y, v, atol=1e-12)


def test_3_hz_is_slower_than_5_hz() -> None:
    slow, fast = ActionFilter(3.0, FS), ActionFilter(5.0, FS)
    slow.reset(np.zeros(12))
    fast.reset(np.zeros(12))
    step = np.ones(12)
    assert slow(step)[0] < fast(step)[0] < 1.0


@pytest.mark.parametrize("cutoff", [12.5, 13.0, 100.0, 0.0, -1.0])
def test_invalid_cutoff_raises(cutoff: float) -> None:
    with pytest.raises(ValueError, match="filter_cutoff_hz"):
        ActionFilter(cutoff, FS)


def test_env_rejects_cutoff_at_nyquist(make_env) -> None:
    with pytest.raises(ValueError):
        make_env("trotting", filter_cutoff_hz=12.5)


def test_env_accepts_3_hz(make_env) -> None:
    env = make_env("trotting", filter_cutoff_hz=3.0)
    assert env.filter.gain_at(3.0, env.cfg.policy_hz) == pytest.approx(1 / np.sqrt(2), rel=1e-6)
    env.reset(seed=0)
    obs, *_ = env.step(np.zeros(12, dtype=np.float32))
    assert np.isfinite(obs).all()


def test_reference_rate_is_clipped() -> None:
    cur = np.zeros(3)
    np.testing.assert_allclose(
        reference_rate(np.array([0.04, -0.04, 2.0]), cur, 0.04, 13.0), [1.0, -1.0, 13.0]
    )
    np.testing.assert_allclose(reference_rate(-np.ones(3), cur, 0.04, 13.0), [-13.0] * 3)


def bang_bang(n: int) -> np.ndarray:
    """(n, 12) actions jumping between -1 and +1 every step (hip and knee in opposite sense)."""
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)[:, None]
    pattern = np.tile([1.0, -1.0, 1.0], 4)[None, :]
    return (sign * pattern).astype(np.float32)


def random_actions(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, 12)).astype(np.float32)


ROLLOUTS = {
    "random": lambda n: random_actions(0, n),
    "bang-bang": bang_bang,
    "slow-bang-bang": lambda n: np.repeat(bang_bang(n // 10 + 1), 10, axis=0)[:n],
}


@pytest.mark.parametrize("filtered", [True, False], ids=["filter", "no-filter"])
@pytest.mark.parametrize("kind", list(ROLLOUTS))
@pytest.mark.parametrize("task", ["fall-recovery", "trotting"])
def test_limits_hold_over_rollouts(make_env, task: str, kind: str, filtered: bool) -> None:
    env = make_env(
        task,
        episode_s=2.0,
        filter_enabled=filtered,
        terminate_on_body_contact=False,
        terminate_on_tilt=False,
    )
    env.reset(seed=1)
    p = env.physics
    max_step = env.cfg.speed_limit * env.period + 1e-9
    prev = p.joint_reference()
    actions = ROLLOUTS[kind](env.max_steps)
    for a in actions:
        _, _, terminated, truncated, info = env.step(a)
        assert not info["diverged"]
        tau = p.joint_torque()
        assert np.all(np.abs(tau) <= robot.TORQUE_LIMIT + 1e-9), tau
        ref = p.joint_reference()
        assert np.all(ref >= robot.ACTION_LOW - 1e-9) and np.all(ref <= robot.ACTION_HIGH + 1e-9)
        assert np.all(np.abs(ref - prev) <= max_step), np.abs(ref - prev).max()
        prev = ref
        if terminated or truncated:
            break
    assert env.steps == env.max_steps


def test_torque_clamp_binds_every_substep(make_env) -> None:
    """Step the physics 1 ms at a time under bang-bang rates: no substep exceeds the peak torque,
    and the clamp is reached (so the check is not vacuous)."""
    import mujoco

    env = make_env("fall-recovery", filter_enabled=False)
    env.reset(seed=0, options={"pose": "stand", "yaw": 0.0})
    m, d = env.model, env.physics.data
    peak = np.zeros(12)
    for a in bang_bang(10):
        ref = robot.action_to_reference(a)
        d.ctrl[:] = reference_rate(ref, d.act, env.period, env.cfg.speed_limit)
        for _ in range(env.n_substeps):
            mujoco.mj_step(m, d)
            tau = np.abs(d.actuator_force)
            assert np.all(tau <= robot.TORQUE_LIMIT + 1e-9)
            peak = np.maximum(peak, tau)
    np.testing.assert_allclose(peak, robot.TORQUE_LIMIT, rtol=1e-9)


def test_reference_reaches_target_in_one_period_when_slow(make_env) -> None:
    """A small step of the target is met exactly at the end of the 40 ms period
    (interpolation inside mj_step), a large one is rate limited."""
    env = make_env("fall-recovery", filter_enabled=False, init_joint_noise=0.0)
    env.reset(seed=0, options={"pose": "stand", "yaw": 0.0})
    q0 = env.physics.joint_reference()
    target = q0 + 0.1  # 2.5 rad/s < 13 rad/s
    amap = env.action_map
    env.step(amap.to_action(target).astype(np.float32))
    np.testing.assert_allclose(env.physics.joint_reference(), target, atol=1e-9)
    far = np.clip(q0 + 1.0, amap.low, amap.high)
    env.step(amap.to_action(far).astype(np.float32))
    moved = env.physics.joint_reference() - target
    np.testing.assert_allclose(
        np.abs(moved), np.minimum(np.abs(far - target), 13.0 * 0.04), atol=1e-9
    )
