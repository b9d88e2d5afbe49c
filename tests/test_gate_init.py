"""Stage-2 gate initialisation (random / uniform / skills), the gate's learning rate and its
load-balancing loss."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
import torch

from melacli.checkpoint import load_policy
from melacli.nets import build_actor
from melacli.train import copies
from melacli.train import gate_init as gi
from melacli.train import gate_targets as gt
from melacli.train.runconfig import load_run_config
from melacli.train.sac import SAC, SACConfig, gate_balance_loss, gate_prior_loss


def _mela(seed: int = 0, arch: str = "mela"):
    return build_actor(arch, n_experts=8, seed=seed)


def _batch(seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(64, 25, generator=g),
        "action": torch.rand(64, 12, generator=g) * 2 - 1,
        "reward": torch.rand(64, generator=g),
        "next_obs": torch.randn(64, 25, generator=g),
        "done": torch.zeros(64),
    }


def test_uniform_gate_gives_every_expert_one_nth() -> None:
    actor = _mela()
    gi.uniform(actor)
    obs = torch.randn(64, 25)
    assert torch.allclose(actor.gate_weights(obs), torch.full((64, 8), 1 / 8))


def test_skill_targets_keep_the_random_split_inside_the_chosen_group() -> None:
    alpha0 = torch.tensor([[0.1, 0.1, 0.1, 0.2, 0.1, 0.1, 0.2, 0.1]] * 2)
    labels = torch.tensor([0, 1])
    t = gt.skill_targets(alpha0, labels, 4)
    assert torch.allclose(t[0], torch.tensor([0.2, 0.2, 0.2, 0.4, 0, 0, 0, 0]))
    assert torch.allclose(t[1], torch.tensor([0, 0, 0, 0, 0.2, 0.2, 0.4, 0.2]))


def test_is_fallen_rule() -> None:
    cfg = gi.GateInitConfig(fallen_tilt_deg=30, fallen_height=0.7)
    assert not gi.is_fallen(math.radians(10), 0.47, cfg, 0.48)
    assert gi.is_fallen(math.radians(40), 0.47, cfg, 0.48)
    assert gi.is_fallen(math.radians(5), 0.30, cfg, 0.48)


def test_skills_fit_routes_fallen_states_to_the_fall_recovery_copies(one_torch_thread) -> None:
    """On states of the expert switch, the fitted gate gives the switch's group most of the
    weight, and the split inside the group stays spread (no copy takes everything)."""
    # 4 s episodes: six resets in 600 samples, so some start in fall poses (a good trotting
    # expert may never fall in one long episode)
    cfg = load_run_config("cotrain", "quick", ["env.episode_s=4"]).env
    fr, _ = load_policy("fall-recovery")
    tr, _ = load_policy("trotting")
    g = gi.GateInitConfig(mode="skills", samples=600, updates=300)
    obs, labels = gi.collect(cfg, fr, tr, g, seed=3)
    assert obs.shape == (600, 25) and labels.shape == (600,)
    assert 0 < (labels == 0).sum() < 600  # episodes start fallen and upright
    again, labels2 = gi.collect(cfg, fr, tr, g, seed=3)
    assert np.array_equal(obs, again) and np.array_equal(labels, labels2)
    actor = _mela(1)
    fit = gi.fit_skills(actor, obs, labels, g, seed=3)
    assert fit["gate_init/loss_end"] < fit["gate_init/loss_start"]
    assert fit["gate_init/accuracy"] > 0.95
    assert fit["gate_init/entropy"] > 1.2  # ~log 4: spread over the group's four copies
    with torch.no_grad():
        alpha = actor.gate_weights(torch.from_numpy(obs))
    grp = gt.group_weights(alpha, 4)
    assert float(grp[torch.from_numpy(labels) == 0, 0].mean()) > 0.75
    assert float(grp[torch.from_numpy(labels) == 1, 1].mean()) > 0.9


def test_gate_balance_loss_values() -> None:
    n = 8
    assert float(gate_balance_loss(torch.full((5, n), 1 / n))) == pytest.approx(0.0, abs=1e-6)
    one = torch.zeros(5, n)
    one[:, 2] = 1.0
    assert float(gate_balance_loss(one)) == pytest.approx(math.log(n), rel=1e-5)
    # per-sample one-hot but balanced over the batch: no penalty
    eye = torch.eye(n)
    assert float(gate_balance_loss(eye)) == pytest.approx(0.0, abs=1e-6)


def test_gate_prior_loss_values() -> None:
    p = torch.tensor([[0.5, 0.5, 0.0], [1.0, 0.0, 0.0]])
    assert float(gate_prior_loss(p, p)) == pytest.approx(0.0, abs=1e-6)
    q = torch.tensor([[0.25, 0.75, 0.0], [0.5, 0.25, 0.25]])
    # row 1: 0.5 log(0.5/0.25) + 0.5 log(0.5/0.75); row 2: log(1/0.5); the mean of the two
    row1 = 0.5 * math.log(2.0) + 0.5 * math.log(2.0 / 3.0)
    assert float(gate_prior_loss(q, p)) == pytest.approx((row1 + math.log(2.0)) / 2, rel=1e-5)


def test_gate_prior_term_keeps_the_gate_near_its_start(one_torch_thread) -> None:
    """With the gate prior, updates on the same batches leave the gate's routing closer to the
    initial gate's than without it, and the term's loss is reported."""
    kl = {}
    for coef in (0.0, 1.0):
        torch.manual_seed(0)
        actor = _mela(2)
        start = copy.deepcopy(actor)
        sac = SAC(SACConfig(gate_prior=coef, batch_size=64, lr=1e-2), actor)
        batch = _batch(0)
        for _ in range(30):
            m = sac.update(batch)
        assert ("loss/gate_prior" in m) == (coef > 0)
        with torch.no_grad():
            kl[coef] = float(
                gate_prior_loss(actor.gate_weights(batch["obs"]), start.gate_weights(batch["obs"]))
            )
    assert kl[1.0] < 0.5 * kl[0.0]
    with pytest.raises(ValueError, match="gated actor"):
        SAC(SACConfig(gate_prior=1.0), build_actor("expert"))


def test_gate_learning_rate_scale_makes_its_own_param_group() -> None:
    actor = _mela()
    cfg = SACConfig(gate_lr_scale=0.1, lr=1e-3)
    sac = SAC(cfg, actor)
    groups = sac.actor_opt.param_groups
    assert len(groups) == 2
    gate_ids = {id(p) for p in actor.gate.parameters()}
    assert {id(p) for p in groups[1]["params"]} == gate_ids
    assert groups[1]["lr"] == pytest.approx(1e-4) and groups[0]["lr"] == pytest.approx(1e-3)
    assert len(SAC(SACConfig(), _mela()).actor_opt.param_groups) == 1


def test_gate_balance_term_moves_the_gate_towards_balance(one_torch_thread) -> None:
    """With the balance term, updates on the same batches leave the gate closer to uniform use
    than without it."""
    kl = {}
    for coef in (0.0, 1.0):
        torch.manual_seed(0)
        actor = _mela(2)
        with torch.no_grad():
            actor.gate.net.layers[-1].bias[:] = torch.tensor([4.0, 0, 0, 0, 0, 0, 0, 0])
        sac = SAC(SACConfig(gate_balance=coef, batch_size=64, lr=1e-3), actor)
        batch = _batch(0)
        for _ in range(30):
            sac.update(batch)
        with torch.no_grad():
            kl[coef] = float(gate_balance_loss(actor.gate_weights(batch["obs"])))
    assert kl[1.0] < kl[0.0] - 0.05


def test_cotrain_presets_choose_their_gate_init() -> None:
    assert load_run_config("cotrain", "paper").gate_init.mode == "random"
    assert load_run_config("cotrain", "quick").gate_init.mode == "skills"


def test_steer_split_leads_left_and_right() -> None:
    goal = torch.tensor([[0.0, 2.0], [2.0, 0.0], [0.0, -2.0]])  # left, ahead, right
    s = gt.steer_split(goal, 4, 20.0)
    assert torch.allclose(s.sum(-1), torch.ones(3))
    assert s[0].argmax() == 0 and s[0, 0] > 0.6
    assert s[2].argmax() == 1 and s[2, 1] > 0.6
    assert s[1, 0] == pytest.approx(float(s[1, 1])) and s[1, 0] < 0.25  # ahead: neither leads
    t = gt.steer_targets(goal, torch.tensor([0, 1, 1]), 4, 20.0)
    assert torch.allclose(t[0, 4:], torch.zeros(4)) and torch.allclose(t[1, :4], torch.zeros(4))


def test_steer_needs_three_copies_per_group() -> None:
    from melacli.errors import MelaError

    actor = build_actor("mela", n_experts=4, seed=0)
    obs = np.zeros((4, 25), np.float32)
    with pytest.raises(MelaError, match="gate_init.steer"):
        gi.fit_skills(actor, obs, np.zeros(4, np.int64), gi.GateInitConfig(steer=True), 0)


def test_prior_weight_falls_linearly_after_the_actor_delay() -> None:
    sac = SAC(SACConfig(prior_coef=2.0, prior_updates=100, actor_delay=10), _mela())
    assert sac.prior_weight() == 2.0
    sac.n_updates = 60  # 50 actor updates done
    assert sac.prior_weight() == pytest.approx(1.0)
    sac.n_updates = 500
    assert sac.prior_weight() == 0.0
    assert SAC(SACConfig(), _mela()).prior is None


def test_prior_term_keeps_the_actor_near_its_start(one_torch_thread) -> None:
    """The same updates move the deterministic action less with the prior term than without."""
    batch = _batch()
    moved = {}
    for coef in (0.0, 50.0):
        torch.manual_seed(0)
        actor = _mela(3)
        start = torch.tanh(actor(batch["obs"])[0]).detach()
        sac = SAC(SACConfig(prior_coef=coef, batch_size=64, lr=1e-3), actor)
        for _ in range(40):
            sac.update(batch)
        with torch.no_grad():
            now = torch.tanh(actor(batch["obs"])[0])
        moved[coef] = float((now - start).pow(2).sum(-1).mean())
    assert moved[50.0] < 0.5 * moved[0.0]


def test_symmetric_prior_targets_the_mirror_symmetric_part_of_the_start() -> None:
    """``prior_symmetric``: the term is mean_b ||tanh mu(s) - (t(s) + M t(M s)) / 2||^2 with
    t = tanh mu_prior, computed here by hand with the symmetry module's numpy maps."""
    from melacli.env import symmetry

    actor = _mela(6)
    sac = SAC(SACConfig(prior_coef=1.0, prior_symmetric=True, autocast_bf16=False), actor)
    obs = _batch(2)["obs"]
    with torch.no_grad():
        mean = actor(obs)[0] + 0.1  # a moved actor
        t = torch.tanh(sac.prior(obs)[0]).numpy()
        mirrored = torch.from_numpy(symmetry.mirror_obs(obs.numpy())).float()
        tm = symmetry.mirror_action(torch.tanh(sac.prior(mirrored)[0]).numpy())
        target = 0.5 * (t + tm)
        want = float(((torch.tanh(mean).numpy() - target) ** 2).sum(-1).mean())
        assert float(sac._prior_loss(obs, mean)) == pytest.approx(want, rel=1e-5)
        # an asymmetric start: the symmetric target differs from the plain one
        plain = SAC(SACConfig(prior_coef=1.0, autocast_bf16=False), _mela(6))
        assert abs(float(plain._prior_loss(obs, mean)) - want) > 1e-4
    with pytest.raises(ValueError, match="prior_symmetric"):
        SAC(SACConfig(prior_coef=1.0, prior_symmetric=True), _mela(6), obs_dim=23)


def test_prior_free_goal_leaves_out_states_near_the_goal() -> None:
    """``prior_free_goal_m``: a state whose observed goal (obs[23:25], m) is within r adds 0 to
    the batch mean; the others add what they add without the option."""
    actor = _mela(7)
    obs = _batch(3)["obs"].clone()
    n = obs.shape[0]
    obs[:, 23:25] = 0.0
    obs[: n // 2, 23] = 0.2  # near: 0.2 m ahead
    obs[n // 2 :, 24] = -1.5  # far: 1.5 m to the right
    plain = SAC(SACConfig(prior_coef=1.0, autocast_bf16=False), actor)
    free = SAC(SACConfig(prior_coef=1.0, autocast_bf16=False, prior_free_goal_m=0.5), actor)
    with torch.no_grad():
        mean = actor(obs)[0] + 0.1
        per_state = (torch.tanh(mean) - torch.tanh(plain.prior(obs)[0])).pow(2).sum(-1)
        assert float(plain._prior_loss(obs, mean)) == pytest.approx(float(per_state.mean()))
        want = float(per_state[n // 2 :].sum() / n)
        assert float(free._prior_loss(obs, mean)) == pytest.approx(want, rel=1e-5)
        assert want > 0
    with pytest.raises(ValueError, match="prior_free_goal_m"):
        SAC(SACConfig(prior_coef=1.0, prior_free_goal_m=0.5), _mela(7), obs_dim=23)


def test_prior_is_saved_and_restored_with_the_learner() -> None:
    actor = _mela(4)
    sac = SAC(SACConfig(prior_coef=1.0), actor)
    for _ in range(3):
        sac.update(_batch(1))
    state = sac.state_dict()
    other = SAC(SACConfig(prior_coef=1.0), _mela(5))  # a resumed run builds a fresh actor
    other.load_state_dict(state)
    assert other.prior is not None and sac.prior is not None
    for a, b in zip(other.prior.parameters(), sac.prior.parameters()):
        assert torch.equal(a, b)


def test_turning_reference_scales_the_stride_per_side() -> None:
    from melacli.env.config import GaitConfig
    from melacli.env.gait import ReferenceGait, leg_fk

    g = ReferenceGait(GaitConfig())
    for phase in (0.05, 0.3, 0.6, 0.9):
        assert np.allclose(g.joint_reference(phase, 0.0), g._turning_reference(phase, 0.0))
    # at the start of stance a foot is step/2 ahead of its nominal x: left legs (FL 0, HL 2)
    # by (1 - turn), right legs (FR 1, HR 3) by (1 + turn)
    q = g.joint_reference(0.0, 0.5)
    x, _ = leg_fk(q[1::3], q[2::3])
    half = g.step_length / 2
    assert x[0] - g.x0 == pytest.approx(0.5 * half, abs=1e-9)
    assert x[3] - g.x0 == pytest.approx(1.5 * half, abs=1e-9)


def test_steering_copies_are_fitted_to_the_turning_references(one_torch_thread) -> None:
    """With steer_turn, trotting copies N/2 and N/2+1 act like the left / right turning
    reference and no longer like the trotting expert; the other copies are untouched."""
    from melacli.env import layout
    from melacli.interface import policy_trot_goal

    cfg = load_run_config("cotrain", "quick").env
    tr, blob = load_policy("trotting")
    ahead = policy_trot_goal(blob)  # the shipped expert saw a goal ahead (heading hold)
    actor = build_actor("mela", n_experts=8, seed=6, expert_index=list(range(23)))
    for n in range(8):  # the paper's 23 expert inputs: the goal held on course
        actor.load_expert(n, tr.net, tr.expert_in.indices, layout.goal_ahead(ahead))
    g = gi.GateInitConfig(mode="skills", steer=True, steer_turn=1.0, steer_samples=400)
    (left, right), fit = copies.fit_steering_copies(actor, g, cfg, tr, seed=0, trot_goal_m=ahead)
    assert fit["gate_init/steer_left_loss_end"] < fit["gate_init/steer_left_loss_start"]
    bank = actor.experts
    assert not torch.equal(bank.weights[0][4], bank.weights[0][6])
    assert not torch.equal(bank.weights[0][4], bank.weights[0][5])
    assert torch.equal(bank.weights[0][6], bank.weights[0][7])
    # the returned networks are the copies now in slots 4 and 5 (their goal columns folded)
    keep = list(range(23))
    assert torch.equal(left.net.layers[0].weight.T[keep], bank.weights[0][4])
    assert torch.equal(right.net.layers[0].weight.T[keep], bank.weights[0][5])
    assert not any(p.requires_grad for p in right.parameters())


def test_steering_rollouts_drive_the_gate_fit_with_the_side_copy(one_torch_thread) -> None:
    """With steering copies the gate-fit rollout uses them for goals beyond steer_deg: the
    states differ from the plain switch's (which never turns) and are still deterministic."""
    cfg = load_run_config("cotrain", "quick").env
    fr, _ = load_policy("fall-recovery")
    tr, _ = load_policy("trotting")
    g = gi.GateInitConfig(mode="skills", samples=300, steer=True, steer_deg=5.0)
    plain, _ = gi.collect(cfg, fr, tr, g, seed=3)
    spin_l, spin_r = _turning_policy(1.0), _turning_policy(-1.0)
    steered, labels = gi.collect(cfg, fr, tr, g, seed=3, steering=(spin_l, spin_r))
    again, _ = gi.collect(cfg, fr, tr, g, seed=3, steering=(spin_l, spin_r))
    assert np.array_equal(steered, again)
    assert not np.array_equal(steered, plain)
    assert spin_l.calls + spin_r.calls > 0


class _turning_policy(torch.nn.Module):
    """A stand-in steering copy: a constant hip-roll action, counting its calls."""

    def __init__(self, roll: float) -> None:
        super().__init__()
        self.roll, self.calls = roll, 0

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        self.calls += 1
        a = torch.zeros(obs.shape[0], 12)
        a[:, 0::3] = 0.5 * self.roll
        return a, None, None


def test_stop_copy_is_fitted_to_trot_in_place(one_torch_thread) -> None:
    """stop_copy: copy N/2 + 2 (specialise's near-goal copy) is fitted to the reference trot
    on the spot: the fit lowers its loss, only slot 6 moves, and the fitted network is the
    one now in that slot."""
    from melacli.env import layout
    from melacli.interface import policy_trot_goal

    cfg = load_run_config("cotrain", "quick").env
    tr, blob = load_policy("trotting")
    ahead = policy_trot_goal(blob)
    actor = build_actor("mela", n_experts=8, seed=6, expert_index=list(range(23)))
    for n in range(8):
        actor.load_expert(n, tr.net, tr.expert_in.indices, layout.goal_ahead(ahead))
    before = [w.clone() for w in actor.experts.weights[0]]
    g = gi.GateInitConfig(
        mode="skills", steer=True, specialise=True, stop_copy=True, steer_samples=400
    )
    stop, fit = copies.fit_stop_copy(actor, g, cfg, tr, seed=0, trot_goal_m=ahead)
    assert fit["gate_init/stop_loss_end"] < fit["gate_init/stop_loss_start"]
    bank = actor.experts.weights[0]
    assert not torch.equal(bank[6], before[6])
    assert all(torch.equal(bank[n], before[n]) for n in (0, 1, 2, 3, 4, 5, 7))
    assert torch.equal(stop.net.layers[0].weight.T[list(range(23))], bank[6])
    assert not any(p.requires_grad for p in stop.parameters())


def test_stop_copy_drives_the_gate_fit_near_the_goal(one_torch_thread) -> None:
    """With a stop copy the gate-fit rollout uses it for an upright robot within goal_reached
    of its goal (and not otherwise): every goal drawn near makes it drive, deterministically."""
    quick = load_run_config("cotrain", "quick").env
    near = quick.model_copy(update={"goal_near_share": 1.0, "goal_near_m": (0.1, 0.2)})
    far = quick.model_copy(update={"goal_near_share": 0.0, "goal_reached": 0.0})
    fr, _ = load_policy("fall-recovery")
    tr, _ = load_policy("trotting")
    g = gi.GateInitConfig(mode="skills", samples=200, steer=True, specialise=True, stop_copy=True)
    stop = _turning_policy(0.0)
    a, _ = gi.collect(near, fr, tr, g, seed=3, stop=stop)
    assert stop.calls > 0
    again, _ = gi.collect(near, fr, tr, g, seed=3, stop=_turning_policy(0.0))
    assert np.array_equal(a, again)
    unused = _turning_policy(0.0)
    gi.collect(far, fr, tr, g, seed=3, stop=unused)
    assert unused.calls == 0


def test_stop_stride_default_trots_in_place() -> None:
    """The reference trot replayed open loop for 6 s (150 policy steps, seed 0, quick gait):
    at stride 0 it walks backwards (the PD-tracked feet touch down behind the hip), at the
    stop copy's default stride it stays within a few centimetres of its start."""
    from melacli.env.locomotion import LocomotionEnv

    cfg = load_run_config("cotrain", "quick").env.model_copy(update={"task": "trotting"})

    def forward_m(stride: float) -> float:
        env = LocomotionEnv("trotting", cfg)
        env.reset(seed=0, options={"pose": "gait"})
        start, yaw0 = env.physics.base_pos()[:2].copy(), env.physics.yaw()
        for _ in range(150):
            q = env.gait.joint_reference(env.phase + 0.08 / env.gait.period, 0.0, 0.0, stride)
            a = np.clip(env.action_map.to_action(q), -0.995, 0.995).astype(np.float32)
            _, _, term, trunc, _ = env.step(a)
            assert not (term or trunc)
        d = env.physics.base_pos()[:2] - start
        env.close()
        return float(math.cos(yaw0) * d[0] + math.sin(yaw0) * d[1])

    assert forward_m(0.0) < -0.3
    assert abs(forward_m(gi.GateInitConfig().stop_stride)) < 0.1


@pytest.mark.parametrize(
    "fields",
    [{"stop_copy": True}, {"stop_copy": True, "steer": True}],
)
def test_stop_copy_needs_specialise(fields: dict[str, bool]) -> None:
    with pytest.raises(Exception, match="stop_copy.*specialise=true"):
        gi.GateInitConfig(mode="skills", **fields)


def test_spin_reference_sweeps_the_feet_sideways_through_the_hip_roll() -> None:
    """spin (rad/s) moves each stance foot sideways by the arc the trunk turns through above
    it, sweep = stride_gain * spin * stance time * hip x: a front foot from +sweep/2 to
    -sweep/2, a hind foot (hip x < 0) the other way; the foot's height and fore-aft position
    are those of the planar reference."""
    from melacli.env import robot
    from melacli.env.config import GaitConfig
    from melacli.env.gait import ReferenceGait, leg_fk

    g = ReferenceGait(GaitConfig())
    spin = 1.0
    sweep = g.cfg.stride_gain * spin * 0.5 * g.period * robot.HIP_X_OFFSET

    def feet(phase: float, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q = g.joint_reference(phase, 0.0, s)
        x, z_plane = leg_fk(q[1::3], q[2::3])  # in the leg plane tilted by the roll q0
        return x, -z_plane * np.sin(q[0::3]), z_plane * np.cos(q[0::3])  # roll about +x

    # phase 0: FL (front) and HR (hind) start stance, FR and HL start swing
    x, y, z = feet(0.0, spin)
    assert y[0] == pytest.approx(sweep / 2, abs=1e-9)
    assert y[3] == pytest.approx(-sweep / 2, abs=1e-9)
    assert y[1] == pytest.approx(-sweep / 2, abs=1e-9)  # FR ended its stance on the right
    x0, z0 = leg_fk(*(g.joint_reference(0.0)[k::3] for k in (1, 2)))
    assert np.allclose(x, x0, atol=1e-9) and np.allclose(z, z0, atol=1e-9)
    _, y_mid, _ = feet(0.25, spin)  # mid-stance of FL / HR: under the hip
    assert y_mid[0] == pytest.approx(0.0, abs=1e-12) and y_mid[3] == pytest.approx(0.0, abs=1e-12)
    # the right turn mirrors the left one; no spin keeps the roll at 0 (the planar reference)
    q_left, q_right = g.joint_reference(0.1, 0.0, spin), g.joint_reference(0.1, 0.0, -spin)
    assert np.allclose(q_right[0::3], -q_left[0::3]) and np.allclose(q_right[1::3], q_left[1::3])
    assert np.allclose(g.joint_reference(0.3, 0.0, 0.0)[0::3], 0.0)
    assert np.allclose(g.joint_reference(0.3, 0.7, 0.0), g._turning_reference(0.3, 0.7))
    assert math.degrees(float(np.abs(q_left[0::3]).max())) < robot.JOINT_RANGE_DEG["HipX"][1]


def test_steer_split_width_and_floor() -> None:
    goal = torch.tensor([[2.0, 0.0], [1.0, 1.0]])  # ahead, 45 deg left
    wide = gt.steer_split(goal, 4, 20.0, width_deg=10.0, floor=0.05)
    sharp = gt.steer_split(goal, 4, 20.0, width_deg=5.0, floor=0.02)
    # ahead: floor + 0.8 (0.83) * sigmoid(-20 / width)
    assert float(wide[0, 0]) == pytest.approx(0.05 + 0.8 / (1 + math.exp(2.0)), abs=1e-6)
    assert float(sharp[0, 0]) == pytest.approx(0.02 + 0.83 / (1 + math.exp(4.0)), abs=1e-6)
    assert float(sharp[1, 0]) > float(wide[1, 0]) > 0.6


def test_on_the_spot_reference_steps_left_and_right_feet_opposite_ways() -> None:
    """stride 0 with turn t: at the start of stance the left feet are t * step/2 behind their
    nominal x and the right feet t * step/2 ahead; the batch form gives the same joints."""
    from melacli.env.config import GaitConfig
    from melacli.env.gait import ReferenceGait, leg_fk

    g = ReferenceGait(GaitConfig(forward_speed=0.45))
    q = g.joint_reference(0.0, 0.5, 0.0, 0.0)
    x, _ = leg_fk(q[1::3], q[2::3])
    half = g.step_length / 2
    assert x[0] - g.x0 == pytest.approx(-0.5 * half, abs=1e-9)  # FL
    assert x[3] - g.x0 == pytest.approx(0.5 * half, abs=1e-9)  # HR
    for phase in (0.1, 0.3, 0.7):  # stride 0 without a turn: stepping in place
        q = g.joint_reference(phase, stride=0.0)
        x, _ = leg_fk(q[1::3], q[2::3])
        np.testing.assert_allclose(x, g.x0, atol=1e-9)
    rng = np.random.default_rng(0)
    ph, t, sp, st = rng.random(40), rng.uniform(-1, 1, 40), rng.uniform(-2, 2, 40), rng.random(40)
    one = np.stack([g.joint_reference(ph[i], t[i], sp[i], st[i]) for i in range(40)])
    np.testing.assert_allclose(g.joint_references(ph, t, sp, st), one, atol=1e-12)


def test_turning_stop_copy_leads_near_the_goal_at_any_bearing() -> None:
    """near_leads_all (stop_spin): a near goal 90 deg to the left puts 1 - 3 floor on copy 6
    and floor on the steering copies; a far one to the left keeps the left copy's lead."""
    from melacli.env import layout

    obs = torch.zeros(2, 25)
    grav, goal = layout.FIELDS["gravity"], layout.FIELDS["goal"]
    obs[:, grav] = torch.tensor([0.0, 0.0, -1.0])
    obs[0, goal] = torch.tensor([0.0, 0.2])  # 0.2 m to the left: near
    obs[1, goal] = torch.tensor([0.0, 3.0])  # 3 m to the left: far
    labels = torch.tensor([1, 1])
    steer = gt.steer_targets(obs[:, goal], labels, 4, 35.0, floor=0.02)
    plain = gt.specialise_targets(steer, obs, labels, 4, 0.3, 0.02)
    t = gt.specialise_targets(steer, obs, labels, 4, 0.3, 0.02, near_leads_all=True)
    assert torch.allclose(t.sum(-1), torch.ones(2))
    assert t[0, 4:].tolist() == pytest.approx([0.02, 0.02, 0.94, 0.02])
    assert plain[0, 4:].argmax() == 0  # without it the left copy leads the near turn
    assert torch.allclose(t[1], plain[1])


def test_turning_stop_copy_is_fitted_on_the_near_goal_reference(one_torch_thread) -> None:
    """stop_spin: the copy in place is fitted on target following's own reference with every
    goal near (on the spot, turning towards it): the loss falls and only slot 6 moves."""
    from melacli.env import layout
    from melacli.interface import policy_trot_goal

    cfg = load_run_config("cotrain", "quick").env
    tr, blob = load_policy("trotting")
    ahead = policy_trot_goal(blob)
    actor = build_actor("mela", n_experts=8, seed=6)
    for n in range(8):
        actor.load_expert(n, tr.net, tr.expert_in.indices, layout.goal_ahead(ahead))
    before = [w.clone() for w in actor.experts.weights[0]]
    g = gi.GateInitConfig(
        mode="skills",
        steer=True,
        specialise=True,
        stop_copy=True,
        stop_spin=1.0,
        steer_samples=300,
    )
    _, fit = copies.fit_stop_copy(actor, g, cfg, tr, seed=0, trot_goal_m=ahead)
    assert fit["gate_init/stop_loss_end"] < fit["gate_init/stop_loss_start"]
    bank = actor.experts.weights[0]
    assert not torch.equal(bank[6], before[6])
    assert all(torch.equal(bank[n], before[n]) for n in (0, 1, 2, 3, 4, 5, 7))


def test_specialise_targets_seed_one_copy_per_skill() -> None:
    """Fallen rows: copy 0 upside down, 1 on a side, 2 otherwise (floor elsewhere); upright
    rows: the steering copies keep their shares, copy 6 leads near the goal, 7 farther."""
    from melacli.env import layout

    obs = torch.zeros(5, 25)
    grav, goal = layout.FIELDS["gravity"], layout.FIELDS["goal"]
    obs[0, grav] = torch.tensor([0.0, 0.0, 1.0])  # on the back
    obs[1, grav] = torch.tensor([0.0, -0.9, -0.4])  # on a side
    obs[2, grav] = torch.tensor([0.6, 0.0, -0.8])  # pitched over
    for k in (3, 4):
        obs[k, grav] = torch.tensor([0.0, 0.0, -1.0])
    obs[3, goal] = torch.tensor([0.2, 0.0])  # ahead within 0.3 m
    obs[4, goal] = torch.tensor([3.0, 0.0])  # ahead, far
    labels = torch.tensor([0, 0, 0, 1, 1])
    steer = gt.steer_targets(obs[:, goal], labels, 4, 35.0, floor=0.02)
    t = gt.specialise_targets(steer, obs, labels, 4, 0.3, 0.02)
    assert torch.allclose(t.sum(-1), torch.ones(5))
    assert t[:, :4].argmax(-1)[:3].tolist() == [0, 1, 2]
    assert float(t[0, 0]) == pytest.approx(0.94) and float(t[0, 3]) == pytest.approx(0.02)
    assert torch.all(t[:3, 4:] == 0) and torch.all(t[3:, :4] == 0)
    assert t[3, 4:].argmax() == 2 and t[4, 4:].argmax() == 3
    assert torch.allclose(t[3:, 4:6], steer[3:, 4:6])  # the steering copies' shares kept
    with pytest.raises(Exception, match="specialise"):
        gi.fit_skills(
            build_actor("mela", n_experts=6, seed=0),
            np.zeros((4, 25), np.float32),
            np.zeros(4, np.int64),
            gi.GateInitConfig(steer=True, specialise=True),
            0,
        )


def test_steering_copies_fitted_to_target_followings_own_reference(one_torch_thread) -> None:
    """steer_goal: the fit replays target following's steered reference from the gait (no fall
    poses): the first target is that reference's action at reset; both copies move away from
    the trotting expert and the fit lowers its loss."""
    from melacli.env import layout
    from melacli.env.locomotion import LocomotionEnv
    from melacli.interface import policy_trot_goal
    from melacli.train.imitation import ImitationConfig, collect

    quick = load_run_config("cotrain", "quick").env
    gait = quick.gait.model_copy(update={"spin_rate": 1.0})  # quick turns with heading_gain 2
    cfg = quick.model_copy(update={"goal_near_share": 1.0, "gait": gait})
    obs, target = collect(cfg, ImitationConfig(samples=50, noise=0.0), seed=3)
    env = LocomotionEnv(cfg.task, cfg)
    first, _ = env.reset(seed=3, options={"pose": "gait"})
    np.testing.assert_array_equal(obs[0], first)
    stride, turn, spin = env.reference_steer()
    assert stride == quick.gait.spin_stride  # the goal starts 0.15-0.3 m away: on the spot
    q = env.gait.joint_reference(env.phase + 0.08 / env.gait.period, turn, spin, stride)
    np.testing.assert_allclose(target[0], np.clip(env.action_map.to_action(q), -0.995, 0.995))
    tr, blob = load_policy("trotting")
    ahead = policy_trot_goal(blob)
    actor = build_actor("mela", n_experts=8, seed=6)
    for n in range(8):
        actor.load_expert(n, tr.net, tr.expert_in.indices, layout.goal_ahead(ahead))
    g = gi.GateInitConfig(mode="skills", steer=True, steer_goal=True, steer_samples=300)
    _, fit = copies.fit_steering_copies(actor, g, cfg, tr, seed=0, trot_goal_m=ahead)
    assert fit["gate_init/steer_left_loss_end"] < fit["gate_init/steer_left_loss_start"]
    bank = actor.experts
    assert not torch.equal(bank.weights[0][4], bank.weights[0][6])
    assert not torch.equal(bank.weights[0][5], bank.weights[0][6])


def test_fit_in_blend_at_share_one_is_the_plain_fit(one_torch_thread) -> None:
    """A blend at share 1 is the network itself: the blended fit with shares (1,) collects the
    same states and takes the same steps as ``fit_actor``, so both end at the same parameters;
    the base network is never moved."""
    import copy

    from melacli.train.imitation import ImitationConfig, fit_actor, fit_actor_in_blend

    env = load_run_config("cotrain", "quick").env.model_copy(update={"task": "trotting"})
    tr, _ = load_policy("trotting")
    base = copy.deepcopy(tr).requires_grad_(False)
    before = [p.clone() for p in base.parameters()]
    icfg = ImitationConfig(samples=200, updates=30, batch_size=64)
    a, b = copy.deepcopy(tr).requires_grad_(True), copy.deepcopy(tr).requires_grad_(True)
    fa = fit_actor(a, icfg, env, 3, turn=1.0, spin=1.0)
    fb = fit_actor_in_blend(b, base, icfg, env, 3, (1.0,), turn=1.0, spin=1.0)
    assert fb["imitation/loss_start"] == pytest.approx(fa["imitation/loss_start"], rel=1e-5)
    assert fb["imitation/loss_end"] == pytest.approx(fa["imitation/loss_end"], rel=1e-3)
    for p, q in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.allclose(p, q, atol=1e-5)
    assert all(torch.equal(p, q) for p, q in zip(base.parameters(), before, strict=True))


def test_fit_in_blend_turns_at_the_share_of_the_rate(one_torch_thread) -> None:
    """Fitted in the blend at shares (0.5, 1), the half blend with the trotting expert acts
    like the reference at half the turn (hand-built: the same states and target), much better
    than the half blend of a copy fitted alone; the full share still fits the full turn."""
    import copy

    from torch.func import functional_call

    from melacli.train.imitation import (
        ImitationConfig,
        collect,
        fit_actor,
        fit_actor_in_blend,
    )

    env = load_run_config("cotrain", "quick").env.model_copy(update={"task": "trotting"})
    tr, _ = load_policy("trotting")
    base = copy.deepcopy(tr).requires_grad_(False)
    icfg = ImitationConfig(samples=600, updates=400, batch_size=128)
    alone, blended = copy.deepcopy(tr).requires_grad_(True), copy.deepcopy(tr).requires_grad_(True)
    fit_actor(alone, icfg, env, 5, turn=-1.0, spin=-1.0)
    fit_actor_in_blend(blended, base, icfg, env, 5, (0.5, 1.0), turn=-1.0, spin=-1.0)
    obs, half_turn = collect(env, icfg.model_copy(update={"samples": 300}), 5, -0.5, -0.5)
    x = torch.from_numpy(obs)

    def err_at(net: torch.nn.Module, share: float) -> float:
        fixed = dict(base.named_parameters())
        mix = {n: share * p + (1 - share) * fixed[n] for n, p in net.named_parameters()}
        with torch.no_grad():
            mean, _, _ = functional_call(net, mix, (x,))
        return float(torch.mean((torch.tanh(mean) - torch.from_numpy(half_turn)) ** 2))

    assert err_at(blended, 0.5) < 0.5 * err_at(alone, 0.5)
