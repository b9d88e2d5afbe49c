"""The scenario registry: every scenario builds and runs; each disturbance happens when and as
specified (box speed and aim, exactly 1 s of zero motor torque, mass, friction, cliff, seesaw,
gravel collision bits); targets move as stated; parameter errors are one-line MelaErrors."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from melacli.env import robot
from melacli.env.locomotion import LocomotionEnv
from melacli.errors import MelaError
from melacli.eval import metrics as em
from melacli.eval.baseline import BaselineController
from melacli.eval.rollout import run_episode
from melacli.eval.scenarios import SCENARIOS, get_scenario, select
from melacli.eval.scenarios.robustness import BOX_BODY, leg_actuators, robot_mass

SHORT = ["episode_s=0.4"]  # 10 policy steps


def make(name: str, overrides: list[str], seed: int = 0):
    """(scenario, params, env after reset and begin, per-episode state)."""
    s = get_scenario(name)
    p = s.params(overrides)
    env = LocomotionEnv(s.task, s.env_config(p), model=s.build_model(p, np.random.default_rng(0)))
    env.reset(seed=seed, options=s.reset_options(p, 0))
    state: dict = {}
    s.begin(env, p, state)
    return s, p, env, state


def step(s, p, env, state, policy, obs=None):
    s.hook(env, env.t, p, state)
    a, _ = policy.act(obs if obs is not None else np.zeros(25, np.float32), env)
    return env.step(a)


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_every_scenario_runs_with_finite_metrics(name: str) -> None:
    s = SCENARIOS[name]
    extra = ["n_stones=30"] if name == "gravel" else []
    res = run_episode(s, s.params(SHORT + extra), BaselineController(), seed=0, episode=0)
    assert not res.diverged
    assert len(res.trace) == 10
    for k, a in res.trace.data.items():
        assert np.isfinite(np.asarray(a, dtype=float)).all(), k
    for k in ("forward_speed_m_s", "yaw_rate_rad_s", "torque_saturation", "return"):
        assert math.isfinite(res.metrics[k]), k
    assert isinstance(res.success, bool)
    assert s.success_rule  # every scenario states its rule


def test_same_seed_same_episode() -> None:
    s = SCENARIOS["rough-planks"]
    p = s.params(SHORT)
    a = run_episode(s, p, BaselineController(), seed=3, episode=1)
    b = run_episode(s, p, BaselineController(), seed=3, episode=1)
    for k in a.trace.data:
        np.testing.assert_array_equal(a.trace[k], b.trace[k])
    c = run_episode(s, p, BaselineController(), seed=4, episode=1)
    assert not np.array_equal(a.trace["base_pos"], c.trace["base_pos"])


def test_box_reaches_8_m_s_toward_the_trunk_at_at_s_and_hits_it() -> None:
    s, p, env, state = make("box-impact", ["at_s=0.2", "episode_s=1.0"])
    m, d = env.model, env.physics.data
    box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, BOX_BODY)
    assert m.body_mass[box] == pytest.approx(20.0)
    box_geom = int(np.flatnonzero(m.geom_bodyid == box)[0])
    trunk_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "trunk_geom")
    pol = BaselineController()
    pol.reset(env)
    launched_at, hit_at = None, None
    for _ in range(25):
        t = env.t
        s.hook(env, t, p, state)
        if launched_at is None and state.get("launched"):
            launched_at = t
            to_trunk = env.physics.base_pos() - d.xpos[box]
            u = to_trunk / np.linalg.norm(to_trunk)
            v = d.qvel[m.jnt_dofadr[m.body_jntadr[box]] :][:3]
            assert v @ u == pytest.approx(8.0, abs=1e-9)
            assert np.linalg.norm(v) == pytest.approx(8.0, abs=1e-9)
            assert abs(d.xpos[box][2] - env.physics.base_pos()[2]) < 1e-9  # trunk height
        a, _ = pol.act(np.zeros(25, np.float32), env)
        env.step(a)
        pairs = {tuple(sorted(g)) for g in d.contact.geom[: d.ncon].tolist()}
        if hit_at is None and tuple(sorted((box_geom, trunk_geom))) in pairs:
            hit_at = env.t
    assert launched_at == pytest.approx(0.2)
    assert hit_at is not None and hit_at - 0.2 <= 0.12  # 0.3 m gap at 8 m/s: ~40 ms


@pytest.mark.parametrize("legs", ["front", "rear"])
def test_motor_failure_is_zero_torque_for_exactly_1_s(legs: str) -> None:
    s, p, env, state = make(f"motor-failure-{legs}", ["at_s=0.12", "episode_s=1.6"])
    m, d = env.model, env.physics.data
    ids = leg_actuators(m, legs)
    others = np.setdiff1d(env.physics.idx.actuators, ids)
    pol = BaselineController()
    pol.reset(env)
    off_steps = []
    physics_steps_off = 0
    for k in range(int(round(1.6 / env.period))):
        s.hook(env, env.t, p, state)
        off = bool(np.all(m.actuator_gainprm[ids, 0] == 0) and np.all(m.actuator_biasprm[ids] == 0))
        assert np.all(m.actuator_gainprm[others, 0] == robot.KP)
        if off:
            off_steps.append(k)
            assert d.time == pytest.approx(0.12 + (len(off_steps) - 1) * env.period)
        before = int(round(d.time / env.model.opt.timestep))
        a, _ = pol.act(np.zeros(25, np.float32), env)
        env.step(a)
        if off:
            physics_steps_off += int(round(d.time / env.model.opt.timestep)) - before
            assert np.all(d.actuator_force[ids] == 0.0)
        else:
            assert np.all(m.actuator_gainprm[ids, 0] == robot.KP)
    assert off_steps == list(range(3, 28))  # policy steps 3..27: t in [0.12, 1.12)
    assert physics_steps_off == 1000  # 1 s at 1 kHz, exactly


def test_motor_failure_times_must_lie_on_the_policy_grid() -> None:
    with pytest.raises(MelaError, match="multiple of the 0.04 s"):
        get_scenario("motor-failure-front").params(["at_s=0.05"])
    with pytest.raises(MelaError, match="duration_s"):
        get_scenario("motor-failure-rear").params(["duration_s=1.01"])


@pytest.mark.parametrize("pct", [60, 70, 75, 125, 130, 140])
def test_mass_variants_weigh_what_was_asked(pct: int) -> None:
    s = get_scenario(f"mass-{pct}")
    m = s.build_model(s.params(), np.random.default_rng(0))
    base = mujoco.MjModel.from_xml_path(str(robot.scene_path()))
    assert robot_mass(base) == pytest.approx(40.0)
    assert robot_mass(m) == pytest.approx(0.4 * pct)
    trunk = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "trunk")
    np.testing.assert_allclose(m.body_inertia[trunk], base.body_inertia[trunk] * pct / 100)


def test_mass_parameter_and_bounds() -> None:
    s = get_scenario("mass")
    m = s.build_model(s.params(["scale=1.4"]), np.random.default_rng(0))
    assert robot_mass(m) == pytest.approx(56.0)
    with pytest.raises(MelaError, match="scale"):
        s.params(["scale=10"])


def test_slippery_floor_friction_governs() -> None:
    s = get_scenario("slippery")
    m = s.build_model(s.params(), np.random.default_rng(0))
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert m.geom_friction[floor, 0] == pytest.approx(0.1)
    foot = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, robot.FOOT_GEOMS[0])
    assert m.geom_priority[floor] > m.geom_priority[foot]


def test_push_on_the_slippery_floor_sets_only_the_floor_friction() -> None:
    s = get_scenario("push")
    floor_of = lambda m: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")  # noqa: E731
    m = s.build_model(s.params(["friction=0.1"]), np.random.default_rng(0))
    assert m.geom_friction[floor_of(m)].tolist() == pytest.approx([0.1, 0.02, 0.001])
    m = s.build_model(s.params(), np.random.default_rng(0))
    assert m.geom_friction[floor_of(m)].tolist() == pytest.approx([1.0, 0.02, 0.001])


def test_cliff_starts_on_the_platform_1_m_up() -> None:
    s, p, env, state = make("cliff", [])
    pos = env.physics.base_pos()
    m, d = env.model, env.physics.data
    gid = np.zeros(1, np.int32)
    dist = mujoco.mj_ray(m, d, pos, np.array([0, 0, -1.0]), None, 1, env.physics.idx.trunk, gid)
    assert pos[2] - dist == pytest.approx(1.0, abs=1e-6)
    mujoco.mj_step(m, d, nstep=200)
    assert env.physics.base_height() > 1.3  # standing on it, not inside it
    ahead = np.array([p.edge_m + 0.1, 0.0, 2.0])
    assert mujoco.mj_ray(m, d, ahead, np.array([0, 0, -1.0]), None, 1, -1, gid) == pytest.approx(2)


def test_gravel_stones_do_not_collide_with_each_other_and_sleep() -> None:
    s = get_scenario("gravel")
    m = s.build_model(s.params(["n_stones=40"]), np.random.default_rng(0))
    stones = [i for i in range(m.nbody) if (m.body(i).name or "").startswith("stone")]
    assert len(stones) == 40
    g = np.flatnonzero(np.isin(m.geom_bodyid, stones))
    ct, ca = m.geom_contype[g], m.geom_conaffinity[g]
    assert np.all((ct & ca) == 0)  # stone-stone: no contact
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert np.all(ct & m.geom_conaffinity[floor])
    sizes = set(np.round(m.geom_size[g, 0] * 2, 4))
    assert sizes <= {0.02, 0.035, 0.05}
    assert m.opt.enableflags & mujoco.mjtEnableBit.mjENBL_SLEEP
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    assert d.ntree_awake < m.ntree  # the stones start asleep


def test_seesaw_starts_low_end_down_within_10_deg() -> None:
    s, p, env, state = make("seesaw", [])
    m, d = env.model, env.physics.data
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "seesaw_hinge")
    np.testing.assert_allclose(m.jnt_range[j], np.radians([-10, 10]))
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "seesaw")
    x_axis = d.xmat[b].reshape(3, 3)[:, 0]
    assert math.degrees(math.asin(x_axis[2])) == pytest.approx(10.0, abs=1e-6)  # +x end up


@pytest.mark.parametrize(("deg", "edge"), [(10.0, 0.049), (5.0, 0.0)])
def test_hillside_rises_from_its_edge_at_its_angle(deg: float, edge: float) -> None:
    """``hillside``: rays straight down meet the floor before the foot (x = 0.6 m) and the
    slope's top beyond it at edge + (x - 0.6) tan(angle); the robot starts on the floor."""
    s, p, env, _ = make("hillside", [f"slope_deg={deg}", f"edge_m={edge}"])
    m, d = env.model, env.physics.data
    geomid = np.zeros(1, np.int32)
    for x, want in [(0.5, 0.0), (0.7, edge + 0.1 * math.tan(math.radians(deg)))]:
        for y in (-1.4, 0.0, 1.4):
            dist = mujoco.mj_ray(
                m, d, np.array([x, y, 3.0]), np.array([0, 0, -1.0]), None, 1, -1, geomid
            )
            assert 3.0 - dist == pytest.approx(want, abs=1e-9), (x, y)
    assert env.physics.base_pos()[2] < 0.6  # on the floor, not on the slope
    assert p.start_m == 0.6 and p.climb_m == 1.5


def test_edge_figures_time_each_pair_of_feet_onto_the_slope() -> None:
    """Hand-made trace, 0.04 s rows, edge at x = 0.6 m: the front feet stand beyond it at
    0.4 s (FL) and 0.48 s (FR), the hind feet at 1.2 s (HL) and 1.6 s (HR). A hind foot in
    contact before the edge (stubbing its face) or beyond it in the air does not count."""
    t = np.arange(1, 51) * 0.04
    x = np.full((50, 4), 0.5)
    c = np.zeros((50, 4), bool)
    for j, k in enumerate((9, 11, 29, 39)):  # row k: time (k + 1) 0.04
        x[k:, j] = 0.7
        c[k:, j] = True
    c[:9, 2:] = True  # hind feet on the floor, against the edge, before they are up
    x[20, 3], c[20, 3] = 0.7, False  # HR swings over the edge at 0.84 s and comes back
    pos = np.zeros((50, 4, 3))
    pos[..., 0] = x
    tr = em.Trace(data={"time": t, "foot_contact": c, "foot_pos": pos})
    f = em.edge_figures(tr, 0.6)
    assert f["front_on_s"] == pytest.approx(0.48)
    assert f["hind_on_s"] == pytest.approx(1.6)
    assert f["edge_hold_s"] == pytest.approx(1.12)
    assert em.stood_beyond(tr, 0.6, (2,)) == pytest.approx(1.2)
    assert math.isnan(em.stood_beyond(tr, 0.8, (0, 1)))  # never beyond 0.8 m
    old = em.Trace(data={"time": t, "foot_contact": c})  # a trace from before foot_pos
    assert all(math.isnan(v) for v in em.edge_figures(old, 0.6).values())


def test_hillside_and_seesaw_report_the_edge_figures() -> None:
    """A real episode of each records foot positions and reports the three edge figures."""
    for name in ("hillside", "seesaw"):
        s = get_scenario(name)
        p = s.params(["episode_s=0.4"])
        res = run_episode(s, p, BaselineController(), seed=0, episode=0)
        assert res.trace["foot_pos"].shape == (10, 4, 3)
        assert {"front_on_s", "hind_on_s", "edge_hold_s"} <= set(res.metrics), name


def test_the_ground_of_the_upright_rule_is_under_the_trunk_or_the_feet_if_lower() -> None:
    """A slab under the trunk between the feet: the ground is the floor the feet stand on (a
    ray under the trunk alone gave the slab's top, and a robot trotting upright over a slab
    then counted as not upright). On a plane (a 10 deg slope) it is the plane under the trunk,
    no lower."""
    from melacli.env import robot
    from melacli.eval.rollout import _Recorder
    from melacli.eval.scenarios.base import WORLD

    s = get_scenario("flat")
    p = s.params([])
    spec = mujoco.MjSpec.from_file(str(robot.scene_path()))
    spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.075], pos=[0, 0, 0.075], **WORLD
    )
    env = LocomotionEnv(s.task, s.env_config(p), model=spec.compile())
    env.reset(seed=0, options=s.reset_options(p, 0))
    rec, ph = _Recorder(env), env.physics
    assert (np.abs(ph.foot_pos()[:, 0]) > 0.1).all()  # every foot beside the slab
    assert rec.surface_below(env, ph.base_pos(), rec.trunk) == pytest.approx(0.15)
    assert rec.ground_under(env, ph.base_pos()) == pytest.approx(0.0, abs=1e-9)

    s, p, env, _ = make("hillside", ["slope_deg=10", "edge_m=0", "start_m=0.45"])
    ph, d = env.physics, env.physics.data
    d.qpos[0], d.qpos[2] = 2.0, 0.9  # over the slope, every foot above it
    mujoco.mj_forward(env.model, d)
    rec = _Recorder(env)
    plane = (2.0 - 0.45) * math.tan(math.radians(10))
    assert rec.surface_below(env, ph.base_pos(), rec.trunk) == pytest.approx(plane, abs=1e-6)
    assert rec.ground_under(env, ph.base_pos()) == pytest.approx(plane, abs=0.01)


def test_target_following_path_straight_then_sine() -> None:
    s = get_scenario("target-following")
    p = s.params()
    g3 = s.goal_at(None, 3.0, p, {})
    assert g3 == pytest.approx([0.5 + 0.25 * 3.0, 0.0])
    g7 = s.goal_at(None, 7.0, p, {})
    assert g7[1] == 0.0
    g10 = s.goal_at(None, 10.0, p, {})
    assert g10[1] == pytest.approx(math.sin(2 * math.pi * 3 / 12))
    assert s.reset_options(p, 0)["pose"] == "prone"


def test_target_following_splits_the_error_into_lag_gain_and_yaw_offset() -> None:
    """A hand-made follower of note S3's course: 0.6 m behind in x, sideways at half the
    target's amplitude and 1.6 s late, yaw 10 deg throughout: the figures say exactly that."""
    from melacli.eval import metrics as em

    s = get_scenario("target-following")
    p = s.params()
    t = np.round(np.arange(1, 1001) * 0.04, 10)
    goal = np.array([s.goal_at(None, float(ti), p, {}) for ti in t])
    late = np.clip(t - 1.6, 0, None)
    y = 0.5 * np.array([s.goal_at(None, float(ti), p, {})[1] for ti in late])
    pos = np.stack([goal[:, 0] - 0.6, y, np.full(len(t), 0.48)], axis=1)
    rpy = np.zeros((len(t), 3))
    rpy[:, 2] = math.radians(10.0)
    tr = em.Trace(data={"time": t, "base_pos": pos, "goal": goal, "rpy": rpy})
    f = s.extra_metrics(tr, p)
    assert f["along_track_lag_m"] == pytest.approx(0.6, abs=1e-9)
    assert f["lateral_gain"] == pytest.approx(0.5, abs=0.02)
    assert f["lateral_lag_s"] == pytest.approx(1.6, abs=1e-9)
    assert f["yaw_offset_deg"] == pytest.approx(10.0)
    assert f["yaw_offset_straight_deg"] == pytest.approx(10.0)
    rows = t >= p.settle_s
    assert f["lateral_error_m"] == pytest.approx(np.mean(np.abs(goal[rows, 1] - y[rows])))
    assert f["lateral_error_m"] > 0.3  # half the amplitude, a quarter-period late
    assert math.isnan(em.lateral_tracking(t, y, np.zeros(len(t)))[0])


def test_variable_speed_target_integrates_the_speeds() -> None:
    s = get_scenario("variable-speed")
    p = s.params(["speeds_m_s=[0.1, 0.4]", "segment_s=2"])
    assert s.goal_at(None, 1.0, p, {})[0] == pytest.approx(0.5 + 0.1)
    assert s.goal_at(None, 3.0, p, {})[0] == pytest.approx(0.5 + 0.2 + 0.4)
    assert s.goal_at(None, 5.0, p, {})[0] == pytest.approx(0.5 + 0.2 + 0.8 + 0.4)


def test_steering_target_left_then_right_of_the_heading() -> None:
    s, p, env, state = make("steering-on-spot", ["switch_s=0.08"])
    assert np.arctan2(*env.goal[::-1]) == pytest.approx(math.pi / 2)
    pol = BaselineController()
    pol.reset(env)
    step(s, p, env, state, pol)
    step(s, p, env, state, pol)  # t = 0.04 -> still left; the hook at 0.08 moves it right
    s.hook(env, env.t, p, state)
    delta = env.goal - env.physics.base_pos()[:2]
    bearing = math.atan2(delta[1], delta[0]) - env.physics.yaw()
    assert math.degrees(bearing) == pytest.approx(-90.0, abs=1.0)


def test_steering_right_first_mirrors_the_phases() -> None:
    """``first=right``: the target starts 90 deg to the right and moves to the left of the
    heading at the switch; the command's target is held at -90 deg, then +90 deg."""
    s, p, env, state = make("steering-on-spot", ["switch_s=0.08", "first=right"])
    assert [ph[0] for ph in p.phases()] == ["right", "left"]
    assert np.arctan2(*env.goal[::-1]) == pytest.approx(-math.pi / 2)
    pol = BaselineController()
    pol.reset(env)
    step(s, p, env, state, pol)
    step(s, p, env, state, pol)
    s.hook(env, env.t, p, state)
    delta = env.goal - env.physics.base_pos()[:2]
    bearing = math.atan2(delta[1], delta[0]) - env.physics.yaw()
    assert math.degrees(bearing) == pytest.approx(90.0, abs=1.0)
    c = get_scenario("steering-command")
    q = c.params(["first=right"])
    assert np.arctan2(*c.goal_at(None, 0.0, q, {})[::-1]) == pytest.approx(-math.pi / 2)
    assert np.arctan2(*c.goal_at(None, 7.0, q, {})[::-1]) == pytest.approx(math.pi / 2)


def test_steering_command_holds_the_target_beside_the_robot() -> None:
    """``steering-command``: the target stays radius_m (0.25 m) away at +90 deg of the
    heading, whatever the robot does, and at -90 deg from switch_s on."""
    s, p, env, state = make("steering-command", ["switch_s=0.2"])
    pol = BaselineController()
    pol.reset(env)
    for _ in range(8):  # 0.32 s: left, then right after the hook at 0.2 s
        s.hook(env, env.t, p, state)
        delta = env.goal - env.physics.base_pos()[:2]
        bearing = math.degrees(
            math.remainder(math.atan2(delta[1], delta[0]) - env.physics.yaw(), 2 * math.pi)
        )
        assert np.hypot(*delta) == pytest.approx(0.25, abs=1e-9)
        assert bearing == pytest.approx(90.0 if env.t < 0.2 - 1e-9 else -90.0, abs=1e-6)
        a, _ = pol.act(np.zeros(25, np.float32), env)
        env.step(a)


def test_steering_command_success_needs_a_turn_each_way() -> None:
    """A hand-made spin: 1 rad/s left for 6 s, then 0.5 rad/s right: both turns exceed
    0.9 x 90 deg, turning rates 1.0 and -0.5 rad/s, a success; left throughout: a failure."""
    from melacli.eval import metrics as em

    s = get_scenario("steering-command")
    p = s.params()
    t = np.round(np.arange(1, 301) * 0.04, 10)

    def trace(rate_right: float) -> em.Trace:
        yaw = np.where(t <= 6.0, t, 6.0 + rate_right * (t - 6.0))
        rate = np.where(t <= 6.0, 1.0, rate_right)
        rpy = np.zeros((len(t), 3))
        rpy[:, 2] = np.remainder(yaw + math.pi, 2 * math.pi) - math.pi
        pos = np.zeros((len(t), 3))
        pos[:, 2] = 0.48
        data = {"time": t, "rpy": rpy, "yaw_rate": rate, "base_pos": pos}
        data |= {"tilt": np.zeros(len(t)), "height": pos[:, 2], "trunk_contact": np.zeros(len(t))}
        return em.Trace(data=data)

    good = trace(-0.5)
    f = s.extra_metrics(good, p)
    # the left turn is timed from t = 0 but its heading from the first row (t = 0.04)
    k = np.flatnonzero(t - 0.04 >= 0.9 * math.pi / 2)[0]
    assert f["turn_rate_left_rad_s"] == pytest.approx((t[k] - 0.04) / t[k], abs=1e-9)
    assert f["turn_rate_right_rad_s"] == pytest.approx(-0.5, abs=1e-6)
    assert f["yaw_rate_left_rad_s"] == pytest.approx(1.0)
    assert s.success(good, p)
    assert not s.success(trace(1.0), p)
    # the same spin mirrored, right first: the same figures with the signs and names swapped
    q = s.params(["first=right"])
    mirror = trace(-0.5)
    mirror.data["rpy"] = -mirror.data["rpy"]
    mirror.data["yaw_rate"] = -mirror.data["yaw_rate"]
    g = s.extra_metrics(mirror, q)
    assert g["turn_rate_right_rad_s"] == pytest.approx(-f["turn_rate_left_rad_s"], abs=1e-9)
    assert g["turn_rate_left_rad_s"] == pytest.approx(0.5, abs=1e-6)
    assert g["yaw_rate_right_rad_s"] == pytest.approx(-1.0)
    assert s.success(mirror, q)
    assert not s.success(mirror, p)  # judged left first, it turned the wrong ways


def test_goal_reaching_puts_episode_k_at_its_bearing_and_times_the_reach() -> None:
    """``goal-reaching``: episode k's goal 4 m off at k x 45 deg (episode 8 is episode 0's
    again); a trunk walking straight to it at 0.5 m/s first comes within 0.5 m at 7.0 s."""
    from melacli.eval import metrics as em

    s, p, env, _ = make("goal-reaching", [])
    np.testing.assert_allclose(env.goal, [4.0, 0.0])
    np.testing.assert_allclose(s.reset_options(p, 3)["goal"], [-2 * 2**0.5, 2 * 2**0.5])
    np.testing.assert_allclose(s.reset_options(p, 8)["goal"], [4.0, 0.0], atol=1e-12)
    t = np.round(np.arange(1, 626) * 0.04, 10)
    pos = np.zeros((len(t), 3))
    pos[:, 0], pos[:, 2] = np.minimum(0.5 * t, 3.8), 0.48
    data = {"time": t, "base_pos": pos, "goal": np.tile([4.0, 0.0], (len(t), 1))}
    data |= {"tilt": np.zeros(len(t)), "height": pos[:, 2], "trunk_contact": np.zeros(len(t))}
    tr = em.Trace(data=data)
    f = s.extra_metrics(tr, p)
    assert f["reach_time_s"] == pytest.approx(7.0) and f["final_distance_m"] == pytest.approx(0.2)
    assert s.success(tr, p)
    pos[:, 0] = np.minimum(0.5 * t, 3.0)  # stops 1 m short
    assert not s.success(em.Trace(data=data), p)


def test_fall_poses_cycle_through_the_nine_poses() -> None:
    s = get_scenario("fall-poses")
    poses = [s.reset_options(s.params(), i)["pose"] for i in range(9)]
    assert len(set(poses)) == 9
    assert s.reset_options(s.params(["pose='supine'"]), 4)["pose"] == "supine"


def test_parameter_errors_are_one_line_and_list_the_choices() -> None:
    with pytest.raises(MelaError) as e:
        get_scenario("box-impact").params(["speeed=3"])
    msg = str(e.value)
    assert "\n" not in msg and "speed_m_s" in msg and "at_s" in msg
    with pytest.raises(MelaError, match="greater than 0"):
        get_scenario("box-impact").params(["speed_m_s=-1"])
    with pytest.raises(MelaError, match="choose one of gait"):
        get_scenario("flat").params(["pose='upside'"])
    with pytest.raises(MelaError) as e:
        get_scenario("nope")
    assert "flat" in str(e.value) and "box-impact" in str(e.value) and "\n" not in str(e.value)
    with pytest.raises(MelaError, match="no chosen scenario has this parameter"):
        select("all", ["bogus=1"])
    chosen = dict((s.name, p) for s, p in select("all", ["scale=1.3", "episode_s=2"]))
    assert chosen["mass"].scale == 1.3 and chosen["flat"].episode_s == 2


def test_turning_rate_is_the_mean_yaw_rate_until_the_turn_is_nearly_done() -> None:
    """A heading ramp at +1.5 rad/s to +90 deg, a hold, then -1.0 rad/s from the switch at 6 s:
    the turning rates are the ramps' slopes (not the phase means, which the holds dilute), and
    a turn that stops short of 90 % of the angle has none."""
    from melacli.eval.scenarios.locomotion import _turn_rate

    t = np.round(np.arange(0, 12.0001, 0.04), 10)
    left = np.minimum(1.5 * t, math.pi / 2)
    right = np.where(t > 6.0, np.maximum(-1.0 * (t - 6.0), -math.pi / 2), 0.0)
    yaw = left + right
    rows_l = (t > 1e-9) & (t <= 6.0 + 1e-9)
    rows_r = (t > 6.0 + 1e-9) & (t <= 12.0 + 1e-9)
    assert _turn_rate(t, yaw, 0.0, rows_l, math.pi / 2) == pytest.approx(1.5, abs=1e-9)
    assert _turn_rate(t, yaw, 6.0, rows_r, -math.pi / 2) == pytest.approx(-1.0, abs=1e-9)
    short = np.minimum(1.5 * t, 0.8 * math.pi / 2)
    assert math.isnan(_turn_rate(t, short, 0.0, rows_l, math.pi / 2))


def test_on_the_spot_bearing_error_is_against_the_target_seen_from_the_trunk() -> None:
    """The heading reaches +90 deg and holds; the trunk has walked 0.1 m towards -x by the
    end of the first phase, so the target at (0, 0.25) lies at atan2(0.25, 0.1) = 68.2 deg:
    the scored heading error is 0 and the bearing error 21.8 deg. In the second phase the
    target is dead ahead of a heading of 0: both errors 0."""
    from melacli.eval.scenarios.locomotion import SteeringOnSpot

    s = get_scenario("steering-on-spot")
    assert isinstance(s, SteeringOnSpot)
    p = s.params()
    t = np.round(np.arange(0.04, 12.0001, 0.04), 10)
    yaw = np.where(t <= 6.0 + 1e-9, np.minimum(t, math.pi / 2), 0.0)
    rpy = np.stack([np.zeros_like(t), np.zeros_like(t), yaw], axis=1)
    base = np.zeros((len(t), 3))
    base[:, 0] = np.where(t <= 6.0 + 1e-9, -0.1 * np.minimum(t / 3.0, 1.0), -0.1)
    goal = np.where((t <= 6.0 + 1e-9)[:, None], [0.0, 0.25], [0.15, 0.0])
    tr = em.Trace(data={"time": t, "rpy": rpy, "base_pos": base, "goal": goal})
    f = s._bearing_figures(tr, p)
    assert f["bearing_error_left_end_deg"] == pytest.approx(
        90 - math.degrees(math.atan2(0.25, 0.1))
    )
    assert f["bearing_error_right_end_deg"] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize(
    ("direction", "axis", "sign"), [("left", 1, 1.0), ("right", 1, -1.0), ("front", 0, 1.0)]
)
def test_push_is_force_n_on_the_trunk_for_exactly_duration_s(direction, axis, sign) -> None:
    """200 N on the trunk from 0.12 s for 0.2 s (5 policy steps, 200 physics steps), along the
    heading frame's axis; nothing before or after; the trunk's speed along the push grows."""
    s, p, env, state = make("push", ["at_s=0.12", "episode_s=1.0", f"direction={direction}"])
    d = env.physics.data
    trunk = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_BODY, robot.TRUNK_BODY)
    pol = BaselineController()
    pol.reset(env)
    pushed, v_before, v_after = [], 0.0, 0.0
    angle = {"left": 90.0, "right": -90.0, "front": 0.0}[direction]
    want = np.zeros(6)
    for k in range(int(round(1.0 / env.period))):
        if k == 3:  # the heading at the push's start fixes its direction
            a = env.physics.yaw() + math.radians(angle)
            want[:2] = 200.0 * np.array([math.cos(a), math.sin(a)])
            v_before = float(d.qvel[axis])
        s.hook(env, env.t, p, state)
        f = d.xfrc_applied[trunk].copy()
        if np.any(f != 0):
            pushed.append(k)
            np.testing.assert_allclose(f, want, atol=1e-9)
        a, _ = pol.act(np.zeros(25, np.float32), env)
        env.step(a)
        if k == 7:
            v_after = float(d.qvel[axis])
    assert pushed == [3, 4, 5, 6, 7]  # t in [0.12, 0.32)
    assert sign * (v_after - v_before) > 0.2  # 40 N s on 40 kg, less what the feet hold


def test_push_while_turning_keeps_the_goal_to_the_left() -> None:
    s, p, env, _ = make("push", ["turning=true", "turn_deg=60"])
    g = s.goal_at(env, 0.0, p, {})
    delta = g - env.physics.base_pos()[:2]
    bearing = math.degrees(math.atan2(delta[1], delta[0]) - env.physics.yaw())
    assert bearing == pytest.approx(60.0, abs=1e-6)


def test_a_comma_list_selects_those_scenarios_and_routes_each_override() -> None:
    chosen = select("flat,steering-on-spot,flat", ["radius_m=0.5", "lead_m=2"])
    assert [s.name for s, _ in chosen] == ["flat", "steering-on-spot"]
    flat, steer = (p for _, p in chosen)
    assert flat.lead_m == 2.0 and steer.radius_m == 0.5  # each key where it exists
    with pytest.raises(MelaError, match="no chosen scenario has this parameter"):
        select("flat,steering-on-spot", ["friction=0.2"])
    with pytest.raises(MelaError, match="not-a-scenario"):
        select("flat,not-a-scenario")
