"""The training terrain (``env.terrain``): boxes placed reproducibly within their ranges, clear
of the start, parked when an episode is flat, stood on by the robot, saved and restored exactly,
and nothing at all when off."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from pydantic import ValidationError

from melacli.env.config import EnvConfig
from melacli.env.locomotion import LocomotionEnv, load_model
from melacli.env.poses import lowest_point
from melacli.env.terrain import PARK_Z, PREFIX, Terrain

ON = {"enabled": True, "share": 1.0}


def _env(**terrain) -> LocomotionEnv:
    return LocomotionEnv("target-following", {"terrain": {**ON, **terrain}})


def _corners(env: LocomotionEnv) -> np.ndarray:
    """(n, 8, 3) world corners of every box."""
    t = env.terrain
    assert t is not None
    d = env.physics.data
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    out = []
    for g in t.ids:
        r = d.geom_xmat[g].reshape(3, 3)
        out.append(d.geom_xpos[g] + (signs * env.model.geom_size[g]) @ r.T)
    return np.array(out)


def test_off_by_default_and_model_has_no_boxes() -> None:
    env = LocomotionEnv("target-following")
    assert env.terrain is None
    assert mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, f"{PREFIX}0") == -1


def test_boxes_lie_in_their_ranges_and_clear_of_the_start() -> None:
    cfg = EnvConfig().terrain.model_copy(update=ON)
    env = _env()
    assert len(env.terrain.ids) == cfg.n_boxes
    lim = math.radians(cfg.max_tilt_deg)
    for seed in range(5):
        env.reset(seed=seed)
        assert env.terrain.placed(env.physics.data)
        c = _corners(env)
        top = c[:, :, 2].max(axis=1)
        assert np.all(top >= cfg.top_m[0] - 1e-9) and np.all(top <= cfg.top_m[1] + 1e-9)
        pos = env.physics.data.geom_xpos[env.terrain.ids]
        assert np.all(np.abs(pos[:, :2]) <= cfg.field_m + 2.0)  # pushed out at most to clear
        # no corner of any box within clear_m of the start (the robot's start is the origin)
        assert np.hypot(c[:, :, 0], c[:, :, 1]).min() >= cfg.clear_m - 1e-9
        # tilt: the box's z axis within max_tilt of vertical in roll and pitch together
        for g in env.terrain.ids:
            r = env.physics.data.geom_xmat[g]
            z_axis = r.reshape(3, 3)[:, 2]
            assert math.acos(min(1.0, z_axis[2])) <= math.hypot(lim, lim) + 1e-9
        # the robot starts on the floor (its lowest point just above it), not on or in a box
        assert lowest_point(env.physics) == pytest.approx(0.002, abs=1e-6)


def test_ramps_rise_from_their_edge_at_their_slope() -> None:
    """Every box a ramp: pitched along its length within ramp_deg and not rolled, the top
    face's low edge ramp_edge_m above the floor, its high edge length * sin(angle) higher."""
    env = _env(ramp_share=1.0, ramp_deg=[8.0, 12.0], ramp_edge_m=[0.01, 0.05])
    half = env.model.geom_size[env.terrain.ids]
    for seed in range(3):
        env.reset(seed=seed)
        d = env.physics.data
        for g, h in zip(env.terrain.ids, half, strict=True):
            r = d.geom_xmat[g].reshape(3, 3)
            x_axis, y_axis, z_axis = r[:, 0], r[:, 1], r[:, 2]
            assert abs(y_axis[2]) < 1e-9  # no roll: level across the ramp
            angle = math.degrees(math.asin(abs(x_axis[2])))
            assert 8.0 - 1e-6 <= angle <= 12.0 + 1e-6
            top = d.geom_xpos[g] + h[2] * z_axis  # centre of the top face
            ends = [top + s * h[0] * x_axis for s in (-1.0, 1.0)]
            low, high = sorted(e[2] for e in ends)
            assert 0.01 - 1e-9 <= low <= 0.05 + 1e-9
            assert high - low == pytest.approx(2 * h[0] * math.sin(math.radians(angle)))


def test_no_ramps_keep_the_ground_of_a_seed() -> None:
    """ramp_share 0 (the default) draws nothing more, so a seed's ground is the one it gave
    before ramps existed (first boxes of seed 5 as written at 52f93d7)."""
    env = _env(ramp_deg=[1.0, 2.0])
    env.reset(seed=5)
    first = [[-1.680398217, -1.784924209, -0.053622019], [-1.512671945, -1.872328389, -0.056202043]]
    np.testing.assert_allclose(env.physics.data.mocap_pos[:2], first, atol=1e-8)


def test_slope_rises_from_its_foot_at_its_angle() -> None:
    """A slope in every episode (boxes off): flat floor up to its foot, slope_start_m from the
    start, then slope_edge_m plus r tan(angle) at r m beyond it; the robot starts on the floor."""
    env = _env(
        share=0.0,
        slope_share=1.0,
        slope_deg=[6.0, 12.0],
        slope_start_m=[0.8, 1.5],
        slope_edge_m=[0.01, 0.04],
    )
    t = env.terrain
    assert len(t.ids) == env.cfg.terrain.n_boxes + 1
    for seed in range(4):
        env.reset(seed=seed)
        d = env.physics.data
        g = t.ids[-1]
        up = d.geom_xmat[g].reshape(3, 3)[:, 0]
        angle = math.asin(up[2])
        assert 6.0 - 1e-6 <= math.degrees(angle) <= 12.0 + 1e-6
        heading = up[:2] / np.linalg.norm(up[:2])
        r = np.linspace(0.0, 6.0, 601)
        h = t.ground(d, r[:, None] * heading)
        foot = r[np.argmax(h > 0)]  # first point on the slope
        assert 0.8 - 0.011 <= foot <= 1.5 + 1e-9
        assert np.all(h[r < foot - 1e-9] == 0.0)
        edge = h[r >= foot][0]  # the edge, measured at most 1 cm past the foot
        beyond = r > foot + 0.01
        slope = np.diff(h[beyond]) / np.diff(r[beyond])
        np.testing.assert_allclose(slope, math.tan(angle), rtol=1e-6)
        assert 0.01 - 1e-9 <= edge <= 0.04 + 0.01 * math.tan(angle) + 1e-9
        assert np.all(d.geom_xpos[t.ids[:-1]][:, 2] == PARK_Z)  # share 0: the boxes parked
        assert lowest_point(env.physics) == pytest.approx(0.002, abs=1e-6)


def test_uphill_goals_lie_up_the_slope_past_its_foot() -> None:
    """slope_goal_share 1: every target-following goal of an episode with a slope lies
    slope_goal_m past the foot straight along the slope's heading (on the slope, above its
    edge); with the share 0 the goals of a seed are those drawn without the option."""
    cfg = {"share": 0.0, "slope_share": 0.5, "slope_start_m": [0.8, 1.5]}
    env = _env(**cfg, slope_goal_share=1.0, slope_goal_m=[1.0, 2.0])
    base = _env(**cfg)
    t = env.terrain
    sloped = 0
    for seed in range(12):
        env.reset(seed=seed)
        base.reset(seed=seed)
        if t.slope_line is None:  # no slope this episode: the goal drawn as without the option
            np.testing.assert_array_equal(env.goal, base.goal)
            continue
        sloped += 1
        psi, start = t.slope_line
        rel = env.goal - env.physics.base_pos()[:2]
        along = rel @ np.array([math.cos(psi), math.sin(psi)])
        across = rel @ np.array([-math.sin(psi), math.cos(psi)])
        assert start + 1.0 - 1e-9 <= along <= start + 2.0 + 1e-9
        assert abs(across) < 1e-9
        assert t.ground(env.physics.data, env.goal[None])[0] > 0.05  # on the slope
    assert 3 <= sloped <= 9
    off = _env(**cfg, slope_goal_share=0.0)
    for seed in range(4):
        off.reset(seed=seed)
        base.reset(seed=seed)
        np.testing.assert_array_equal(off.goal, base.goal)


def test_no_slope_adds_no_box_and_a_slope_keeps_the_boxes_of_a_seed() -> None:
    """slope_share 0 (the default) puts no slope box in the model; with one, its draws come
    after the boxes', so seed 5's boxes are the same (as written at 52f93d7)."""
    assert len(_env().terrain.ids) == EnvConfig().terrain.n_boxes
    env = _env(slope_share=0.5)
    env.reset(seed=5)
    first = [[-1.680398217, -1.784924209, -0.053622019], [-1.512671945, -1.872328389, -0.056202043]]
    np.testing.assert_allclose(env.physics.data.mocap_pos[:2], first, atol=1e-8)
    out = []
    for s in range(40):
        env.reset(seed=s)
        out.append(bool(env.physics.data.mocap_pos[env.terrain.mocap[-1], 2] > PARK_Z / 2))
    assert 10 < sum(out) < 30


def test_same_seed_same_ground_other_seed_other_ground() -> None:
    a, b = _env(), _env()
    a.reset(seed=3)
    b.reset(seed=3)
    pa = a.physics.data.mocap_pos.copy()
    assert np.array_equal(pa, b.physics.data.mocap_pos)
    assert np.array_equal(a.physics.data.mocap_quat, b.physics.data.mocap_quat)
    b.reset(seed=4)
    assert not np.allclose(pa, b.physics.data.mocap_pos)


def test_flat_episodes_park_every_box_under_the_floor() -> None:
    env = _env(share=0.0)
    env.reset(seed=0)
    assert not env.terrain.placed(env.physics.data)
    assert np.all(env.physics.data.geom_xpos[env.terrain.ids][:, 2] == PARK_Z)
    share = _env(share=0.5)
    on = []
    for s in range(40):
        share.reset(seed=s)
        on.append(share.terrain.placed(share.physics.data))
    assert 10 < sum(on) < 30


def _box_env(heights: str, top: float | None) -> LocomotionEnv:
    """The standing robot on the floor (``top`` None) or on a flat box ``top`` m high."""
    env = LocomotionEnv(
        "fall-recovery",
        {"terrain": {**ON, "n_boxes": 1, "sizes_m": [(1.5, 1.5, 0.2)], "heights": heights}},
    )
    env.reset(seed=0, options={"pose": "stand", "yaw": 0.0})
    d = env.physics.data
    k = env.terrain.mocap[0]
    d.mocap_pos[k] = [0.0, 0.0, PARK_Z if top is None else top - 0.1]
    d.mocap_quat[k] = [1, 0, 0, 0]
    if top is not None:
        d.qpos[env.physics.idx.root_qpos + 2] += top
    mujoco.mj_forward(env.model, d)
    return env


def test_robot_stands_on_a_box() -> None:
    """A flat 8 cm box moved under the standing robot carries it: the trunk ends ~8 cm higher."""
    heights = []
    for top in (None, 0.08):
        env = _box_env("ground", top)
        for _ in range(25):
            env.step(np.zeros(12))
        heights.append(env.physics.base_pos()[2])
    assert heights[1] - heights[0] == pytest.approx(0.08, abs=0.01)


def test_reward_heights_from_the_ground_under_the_robot() -> None:
    """Standing on a box scores the base-height term as standing on the floor with
    ``heights = "ground"``; with "floor" the trunk is 8 cm too high and the term drops to
    exp(-51.16 * (h - h_target)^2) of the box-raised height (table S3's alpha)."""
    terms = {}
    for heights in ("ground", "floor"):
        for top in (None, 0.08):
            env = _box_env(heights, top)
            _, _, _, _, info = env.step(np.zeros(12))
            terms[heights, top] = (info["reward_terms"]["base_height"], env.physics.base_pos()[2])
    assert terms["ground", 0.08][0] == pytest.approx(terms["ground", None][0], abs=0.02)
    assert terms["floor", None][0] == pytest.approx(terms["ground", None][0], abs=1e-12)
    z = terms["floor", 0.08][1]
    target = EnvConfig(task="fall-recovery").target_height
    assert terms["floor", 0.08][0] == pytest.approx(math.exp(-51.16 * (z - target) ** 2), rel=1e-6)
    assert terms["floor", 0.08][0] < terms["ground", 0.08][0] - 0.05


def test_a_foot_against_a_box_face_stumbles_and_one_on_top_does_not() -> None:
    """``foot_stumble``: the box's face moved 5 mm into the standing robot's front feet makes
    both front feet stumble (a horizontal contact normal) and the term 1 - 2/4; the robot
    standing on the box (vertical normals) and on the floor stumbles with no foot."""
    from melacli.env import rewards as R

    cos60 = math.cos(math.radians(60.0))
    env = _box_env("ground", None)
    p, d = env.physics, env.physics.data
    assert not p.foot_stumbles(cos60).any()  # on the floor
    feet = p.foot_pos()
    r = float(env.model.geom_size[p.idx.foot_geoms[0], 0])
    face = float(feet[:2, 0].min()) + r - 0.005  # both front feet (FL, FR) into the face
    d.mocap_pos[env.terrain.mocap[0]] = [face + 0.75, 0.0, 0.08 - 0.1]
    mujoco.mj_forward(env.model, d)
    st = p.foot_stumbles(cos60)
    assert st.tolist() == [True, True, False, False]
    inputs = env._reward_inputs(*p.contacts())
    assert inputs.foot_stumbles is None  # not weighted: not computed
    inputs.foot_stumbles = st
    assert R.foot_stumble(inputs) == pytest.approx(0.5)
    on_top = _box_env("ground", 0.08)
    for _ in range(25):  # settle onto the box
        on_top.step(np.zeros(12))
    assert on_top.physics.foot_stumbles(cos60).tolist() == [False] * 4
    assert on_top.physics.contacts()[0].all()  # all four feet on the box


def test_ground_heights_by_hand_and_against_mujoco_rays() -> None:
    """A flat box's top (and the floor beside it), a pitched box's sloping face by hand, and
    random points on random boxes against ``mju_rayGeom`` cast down from above."""
    from melacli.env.terrain import ground_heights

    half = np.array([[0.2, 0.2, 0.1], [0.5, 0.3, 0.1]])
    th = math.radians(10.0)
    rot = np.array(
        [np.eye(3), [[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]]]
    )
    centre = np.array([[1.0, 0.0, 0.05], [-1.0, 0.0, 0.0]])
    xy = np.array([[1.0, 0.1], [2.0, 0.0], [-0.9, 0.0], [-1.0, 2.0], [0.5, 0.0], [1.0, -0.5]])
    g = ground_heights(centre[None], rot[None], half, xy[None])[0]
    # pitched about y by th: the top face is sin(th) dx + cos(th) dz = h
    slope = (0.1 - math.sin(th) * 0.1) / math.cos(th)
    np.testing.assert_allclose(g, [0.15, 0.0, slope, 0.0, 0.0, 0.0], atol=1e-12)
    env = _env(clear_m=0.0)
    env.reset(seed=3)
    d, m, t = env.physics.data, env.model, env.terrain
    pts = np.random.default_rng(0).uniform(-3, 3, (400, 2))
    ref = np.zeros(len(pts))
    for k, (x, y) in enumerate(pts):
        for gid in t.ids:
            dist = mujoco.mju_rayGeom(
                d.geom_xpos[gid],
                d.geom_xmat[gid],
                m.geom_size[gid],
                np.array([x, y, 5.0]),
                np.array([0.0, 0.0, -1.0]),
                mujoco.mjtGeom.mjGEOM_BOX,
            )
            if dist >= 0:
                ref[k] = max(ref[k], 5.0 - dist)
    assert np.count_nonzero(ref) > 10
    np.testing.assert_allclose(t.ground(d, pts), ref, atol=1e-9)


def test_state_round_trip_restores_the_ground() -> None:
    a = _env()
    a.reset(seed=7)
    snap = a.get_state()
    pos = a.physics.data.geom_xpos[a.terrain.ids].copy()
    a.reset(seed=8)
    assert not np.array_equal(a.physics.data.geom_xpos[a.terrain.ids], pos)
    a.set_state(snap)
    assert np.array_equal(a.physics.data.geom_xpos[a.terrain.ids], pos)


def test_terrain_on_a_model_without_boxes_is_a_clear_error() -> None:
    from melacli.errors import MelaError

    cfg = EnvConfig.model_validate({"terrain": ON})
    with pytest.raises(MelaError, match="env.terrain"):
        Terrain(load_model(), cfg.terrain)
    assert Terrain(load_model(terrain=cfg.terrain), cfg.terrain).ids.shape == (cfg.terrain.n_boxes,)


@pytest.mark.parametrize(
    ("terrain", "field"),
    [
        ({"top_m": [0.2, 0.1]}, "top_m"),
        ({"sizes_m": [[0.4, 0.4, 0.0]]}, "sizes_m"),
        ({"ramp_deg": [5.0, 50.0]}, "ramp_deg"),
        ({"ramp_edge_m": [0.1, 0.0]}, "ramp_edge_m"),
        ({"ramp_share": 1.5}, "ramp_share"),
        ({"slope_deg": [5.0, 40.0]}, "slope_deg"),
        ({"slope_start_m": [0.1, 1.0]}, "slope_start_m"),
        ({"slope_size_m": [10.0, 0.0, 0.4]}, "slope_size_m"),
    ],
)
def test_bad_ranges_name_the_field(terrain: dict, field: str) -> None:
    with pytest.raises(ValidationError, match=field):
        EnvConfig.model_validate({"terrain": terrain})
