"""SAC: log-prob, smoothing loss, learning a tiny reach task, determinism, exact resume."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
import torch

from melacli.errors import MelaError
from melacli.nets import build_actor
from melacli.train.losses import sample_action, smoothing_loss, tanh_gaussian_log_prob
from melacli.train.replay import ReplayBuffer
from melacli.train.sac import SAC, SACConfig, make_actor

pytestmark = pytest.mark.usefixtures("one_torch_thread")


SMALL_NET = {"expert_hidden": (32, 32)}


def test_tanh_gaussian_log_prob_matches_torch_distributions() -> None:
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(64, 12, generator=g) * 2
    log_std = torch.empty(64, 12).uniform_(math.log(0.2), math.log(0.5), generator=g)
    u = mean + log_std.exp() * torch.randn(64, 12, generator=g) * 3  # reach the tails too
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()),
        [torch.distributions.TanhTransform(cache_size=1)],
    )
    a = torch.tanh(u)
    keep = a.abs().max(-1).values < 0.999  # torch's atanh round trip is inexact near +-1
    ref = dist.log_prob(a).sum(-1)
    ours = tanh_gaussian_log_prob(u, mean, log_std)
    torch.testing.assert_close(ours[keep], ref[keep], atol=1e-3, rtol=1e-4)
    # by hand for one entry
    m, s, x = 0.3, 0.4, 0.7
    by_hand = -0.5 * ((x - m) / s) ** 2 - math.log(s) - 0.5 * math.log(2 * math.pi)
    by_hand -= math.log(1 - math.tanh(x) ** 2)
    value = tanh_gaussian_log_prob(
        torch.tensor([[x]]), torch.tensor([[m]]), torch.tensor([[math.log(s)]])
    )
    assert value.item() == pytest.approx(by_hand, abs=1e-5)
    action, lp = sample_action(mean, log_std, torch.Generator().manual_seed(1))
    assert action.abs().max() < 1 and lp.shape == (64,)


def test_smoothing_loss_by_hand() -> None:
    low = torch.tensor([-1.0, 0.0])
    high = torch.tensor([1.0, 2.0])
    mean_action = torch.tensor([[0.0, 0.0], [1.0, -1.0]])  # references (0, 1) and (1, 0) rad
    q = torch.tensor([[0.3, 1.4], [1.0, 0.0]])  # errors (-0.3, -0.4) -> 0.5 and 0
    assert smoothing_loss(mean_action, q, low, high).item() == pytest.approx(0.25)


def test_smoothing_loss_enters_the_actor_loss_with_its_coefficient() -> None:
    actor = build_actor("expert", seed=0, **SMALL_NET)
    on = SAC(SACConfig(critic_hidden=(16,)), actor, seed=0)
    batch = _robot_batch(32)
    m = on.update(batch)
    assert m["loss/smoothing"] > 0
    off = SAC(SACConfig(critic_hidden=(16,), smoothing_coef=0.0), build_actor("expert"), seed=0)
    assert off.update(batch)["loss/smoothing"] == 0.0


# --------------------------------------------------------------------------------- learning


class ReachEnv:
    """K parallel 2-D point masses: obs (pos, target) in [-1, 1]^4, pos += 0.2 * action.

    Reward -||pos - target|| (m) after each move; episodes of 10 steps end by time limit only.
    """

    horizon = 10
    step_size = 0.2

    def __init__(self, k: int, seed: int) -> None:
        self.k = k
        self.rng = np.random.default_rng(seed)

    def reset(self) -> np.ndarray:
        self.pos = self.rng.uniform(-1, 1, (self.k, 2))
        self.target = self.rng.uniform(-1, 1, (self.k, 2))
        self.t = 0
        return self.obs()

    def obs(self) -> np.ndarray:
        return np.concatenate([self.pos, self.target], 1).astype(np.float32)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        self.pos = self.pos + self.step_size * np.clip(action, -1, 1)
        self.t += 1
        reward = -np.linalg.norm(self.pos - self.target, axis=1)
        return self.obs(), reward.astype(np.float32), self.t >= self.horizon


def _evaluate(policy, seed: int = 123, k: int = 256) -> float:
    env = ReachEnv(k, seed)
    obs, ret, end = env.reset(), np.zeros(k), False
    while not end:
        obs, r, end = env.step(policy(obs))
        ret += r
    return float(ret.mean())


def test_sac_learns_the_reach_task() -> None:
    cfg = SACConfig(
        lr=1e-3,
        gamma=0.9,
        tau=0.01,
        batch_size=128,
        warmup=400,
        smoothing_coef=0.0,
        log_std_min=-5.0,
        log_std_max=0.5,
        init_alpha=0.1,
        critic_hidden=(64, 64),
    )
    actor = build_actor(
        "expert",
        act_dim=2,
        expert_hidden=(64, 64),
        expert_index=slice(0, 4),
        log_std_min=cfg.log_std_min,
        log_std_max=cfg.log_std_max,
        seed=0,
    )
    sac = SAC(cfg, actor, obs_dim=4, act_dim=2, seed=0, joint_pos_slice=None)
    buf = ReplayBuffer(20_000, obs_dim=4, act_dim=2, seed=0)
    env = ReachEnv(8, seed=0)
    rng = np.random.default_rng(0)
    obs = env.reset()
    for _ in range(2_000 // env.k):
        if len(buf) < cfg.warmup:
            action = rng.uniform(-1, 1, (env.k, 2)).astype(np.float32)
        else:
            action = sac.act(obs)
        next_obs, reward, end = env.step(action)
        buf.add_batch(obs, action, reward, next_obs, np.zeros(env.k))  # time limit: bootstrap
        obs = env.reset() if end else next_obs
        if len(buf) >= cfg.warmup:
            for _ in range(4):
                metrics = sac.update(buf.sample(cfg.batch_size))
    assert all(math.isfinite(v) for v in metrics.values())

    learned = _evaluate(lambda o: sac.act(o, deterministic=True))
    random_ = _evaluate(lambda o: rng.uniform(-1, 1, (o.shape[0], 2)))
    still = _evaluate(lambda o: np.zeros((o.shape[0], 2)))
    greedy = _evaluate(lambda o: np.clip((o[:, 2:] - o[:, :2]) / 0.2, -1, 1))
    # hand-derived: standing still costs 10 * E||p - g|| ~ -10.4, the greedy controller ~ -2.2
    assert still < -9 and greedy > -3.5
    assert learned > random_ + 3.0
    assert learned > still + 0.7 * (greedy - still), (learned, still, greedy)


# --------------------------------------------------------------------------------- determinism


def _robot_batch(b: int, seed: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return {
        "obs": torch.randn(b, 25, generator=g),
        "action": torch.rand(b, 12, generator=g) * 2 - 1,
        "reward": torch.rand(b, generator=g),
        "next_obs": torch.randn(b, 25, generator=g),
        "done": (torch.rand(b, generator=g) < 0.1).float(),
    }


def _make(arch: str, seed: int, **cfg_kw) -> SAC:
    kw = {"n_experts": 2, "gate_hidden": (8,)} if arch != "expert" else {}
    actor = build_actor(arch, seed=seed, expert_hidden=(16, 16), **kw)
    return SAC(SACConfig(critic_hidden=(16, 16), **cfg_kw), actor, seed=seed)


def _params(sac: SAC) -> list[torch.Tensor]:
    return [p.detach().clone() for p in [*sac.actor.parameters(), *sac.critic.parameters()]]


@pytest.mark.parametrize("arch", ["expert", "mela", "moe"])
def test_same_seed_gives_bitwise_identical_updates(arch: str) -> None:
    a, b = _make(arch, 5), _make(arch, 5)
    for i in range(4):
        batch = _robot_batch(32, seed=i)
        assert a.update(batch) == b.update(batch)
    for pa, pb in zip(_params(a), _params(b), strict=True):
        assert torch.equal(pa, pb)
    c = _make(arch, 6)
    assert c.update(_robot_batch(32)) != _make(arch, 5).update(_robot_batch(32))


def test_state_dict_round_trip_continues_the_same_run() -> None:
    a = _make("mela", 1)
    for i in range(3):
        a.update(_robot_batch(32, seed=i))
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)
    buffer.seek(0)
    b = _make("mela", 2)  # different initial weights and RNG, all overwritten by the load
    b.load_state_dict(torch.load(buffer, weights_only=True))
    obs = _robot_batch(4, seed=9)["obs"].numpy()
    np.testing.assert_array_equal(a.act(obs, deterministic=True), b.act(obs, deterministic=True))
    np.testing.assert_array_equal(a.act(obs), b.act(obs))  # same sampling RNG state
    for i in range(3, 6):
        batch = _robot_batch(32, seed=i)
        assert a.update(batch) == b.update(batch)
    for pa, pb in zip(_params(a), _params(b), strict=True):
        assert torch.equal(pa, pb)
    assert b.n_updates == 6


def test_bf16_autocast_update_runs_and_keeps_fp32_weights() -> None:
    sac = _make("mela", 0, autocast_bf16=True)
    m = sac.update(_robot_batch(64))
    assert all(math.isfinite(v) for v in m.values())
    assert all(p.dtype == torch.float32 for p in sac.actor.parameters())


def test_config_validation_and_make_actor() -> None:
    with pytest.raises(ValueError):
        SACConfig(log_std_min=0.0, log_std_max=-1.0)
    with pytest.raises(ValueError):
        SACConfig(gamma=1.5)
    with pytest.raises(ValueError):
        SACConfig(lr_typo=1.0)  # type: ignore[call-arg]
    cfg = SACConfig(log_std_min=-3.0, log_std_max=0.0, actor_hidden=(16,), critic_hidden=(8,))
    with pytest.raises(ValueError, match="log-std bounds"):
        SAC(cfg, build_actor("expert"))
    sac = SAC(cfg, make_actor(cfg, "moe", n_experts=2, seed=0), seed=0)
    assert sac.actor.spec["expert_hidden"] == [16] and sac.target_entropy == -12.0


def test_act_shapes_and_range() -> None:
    sac = _make("expert", 0)
    one = sac.act(np.zeros(25, np.float32))
    many = sac.act(np.zeros((3, 25), np.float32), deterministic=True)
    assert one.shape == (12,) and many.shape == (3, 12)
    assert np.all(np.abs(one) <= 1) and many.dtype == np.float32


def test_fractional_updates_per_step_carry_over() -> None:
    sac = _make("expert", 0, updates_per_step=0.25)
    assert [sac.num_updates_for(1) for _ in range(8)] == [0, 0, 0, 1, 0, 0, 0, 1]


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
def test_cuda_without_cuda_is_a_mela_error() -> None:
    with pytest.raises(MelaError, match="CUDA is not available"):
        SAC(SACConfig(device="cuda"), build_actor("expert"))
    with pytest.raises(MelaError, match="not a torch device"):
        SAC(SACConfig(device="tpu9"), build_actor("expert"))


def test_alpha_gradient_written_out_equals_autograd() -> None:
    from melacli.train.losses import alpha_loss, alpha_loss_grad

    g = torch.Generator().manual_seed(0)
    log_prob = torch.randn(257, generator=g) * 3
    log_alpha = torch.tensor(-1.3, requires_grad=True)
    alpha_loss(log_alpha, log_prob, -12.0).backward()
    assert log_alpha.grad is not None
    by_hand = -(log_prob + -12.0).mean()
    assert torch.allclose(alpha_loss_grad(log_prob, -12.0), log_alpha.grad, rtol=1e-6)
    assert torch.allclose(alpha_loss_grad(log_prob, -12.0), by_hand)


@pytest.mark.parametrize("fused", [True, False])
def test_adam_step_equals_optimizer_step_bitwise(fused: bool) -> None:
    from melacli.train.optim import adam_step

    def make() -> tuple[list[torch.Tensor], torch.optim.Adam]:
        g = torch.Generator().manual_seed(0)
        ps = [torch.randn(7, 5, generator=g).requires_grad_(), torch.randn(5, generator=g)]
        ps[1].requires_grad_()
        kw = {"fused": True} if fused else {"foreach": False}
        return ps, torch.optim.Adam(ps, lr=1e-2, weight_decay=1e-3, **kw)

    (pa, oa), (pb, ob) = make(), make()
    g = torch.Generator().manual_seed(1)

    def step_both(n: int) -> None:
        """``n`` steps with the same random gradients: ``opt.step()`` on a, adam_step on b."""
        for _ in range(n):
            grads = [torch.randn(p.shape, generator=g) for p in pa]
            for p, q, gr in zip(pa, pb, grads):
                p.grad, q.grad = gr.clone(), gr.clone()
            oa.step()
            adam_step(ob)

    step_both(5)
    for p, q in zip(pa, pb):
        assert torch.equal(p, q)
    sa, sb = oa.state_dict(), ob.state_dict()
    for k in sa["state"]:
        for name in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(sa["state"][k][name], sb["state"][k][name])
    assert float(sb["state"][0]["step"]) == 5.0
    # a loaded state replaces the one adam_step kept lists of: the next steps use the new one
    snapshot = io.BytesIO()
    torch.save(oa.state_dict(), snapshot)
    step_both(2)
    for opt in (oa, ob):  # each its own copy: load_state_dict keeps the tensors it is given
        snapshot.seek(0)
        opt.load_state_dict(torch.load(snapshot, weights_only=True))
    step_both(1)
    for p, q in zip(pa, pb):
        assert torch.equal(p, q)
    assert float(ob.state_dict()["state"][0]["step"]) == 6.0


def _legacy_critic(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A stacked TwinQ state in the pre-stacking layout (``q1.layers.{i}.weight`` ...)."""
    out = {}
    for name, v in state.items():
        kind, i = name.rstrip("0123456789"), name[len(name.rstrip("0123456789")) :]
        for k in (0, 1):
            out[f"q{k + 1}.layers.{i}.{kind}"] = v[k].clone()
    return out


def _legacy_critic_opt(state: dict, n_layers: int) -> dict:
    per_net = 2 * n_layers
    old = {}
    for j in range(per_net):
        st = state["state"][j]
        for k in (0, 1):
            old[k * per_net + j] = {
                "step": st["step"].clone(),
                "exp_avg": st["exp_avg"][k].clone(),
                "exp_avg_sq": st["exp_avg_sq"][k].clone(),
            }
    group = dict(state["param_groups"][0], params=list(range(2 * per_net)))
    return {"state": old, "param_groups": [group]}


def test_checkpoint_from_before_the_stacked_critics_resumes_exactly() -> None:
    a = _make("expert", 3, autocast_bf16=True)
    for i in range(3):
        a.update(_robot_batch(32, seed=i))
    buffer = io.BytesIO()
    torch.save(a.state_dict(), buffer)  # a file's copy: nothing shared with ``a``
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    n_layers = a.critic.n_layers
    state["critic"] = _legacy_critic(state["critic"])
    state["critic_target"] = _legacy_critic(state["critic_target"])
    state["critic_opt"] = _legacy_critic_opt(state["critic_opt"], n_layers)
    assert "q2.layers.2.bias" in state["critic"] and len(state["critic_opt"]["state"]) == 12
    b = _make("expert", 4, autocast_bf16=True)
    b.load_state_dict(state)
    for i in range(3, 6):
        batch = _robot_batch(32, seed=i)
        assert a.update(batch) == b.update(batch)
    for pa, pb in zip(_params(a), _params(b), strict=True):
        assert torch.equal(pa, pb)


def test_bf16_autocast_only_where_the_cpu_has_bf16_instructions(monkeypatch) -> None:
    """oneDNN emulates bf16 on AVX-512 CPUs without BF16 (3x slower than fp32 there), so the
    update runs in fp32 unless the CPU has AVX-512 BF16 or AMX."""
    from melacli.train import optim

    cpu = torch.device("cpu")
    for avx512_bf16, amx, native in (
        (False, False, False),
        (True, False, True),
        (False, True, True),
    ):
        monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda v=avx512_bf16: v)
        monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda v=amx: v)
        assert optim.native_bf16(cpu) is native
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    assert _make("expert", 0, autocast_bf16=True).bf16 is False
