"""Twin critics: the stacked parameters behave exactly like two separate ReLU MLPs (init,
fp32 forward, bf16 forward and gradients, fused no-grad path), and old checkpoints load."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

from melacli.nets import TwinQ, fused
from melacli.nets.critic import stack_legacy_critic_opt_state
from melacli.nets.mlp import MLP

OBS, ACT, HIDDEN = 25, 12, (64, 32)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _has_amx() -> bool:
    """bf16 matmuls on AMX (the development machine): batched and separate GEMMs agree bit for
    bit there; on other CPUs they may round differently, so only closeness is required."""
    try:
        return "amx_bf16" in Path("/proc/cpuinfo").read_text()
    except OSError:
        return False


def _pair(seed: int = 0) -> tuple[TwinQ, MLP, MLP]:
    """A TwinQ and the two separate MLPs the pre-stacking TwinQ built from the same seed."""
    torch.manual_seed(seed)
    q = TwinQ(OBS, ACT, HIDDEN)
    torch.manual_seed(seed)
    m1, m2 = MLP(OBS + ACT, HIDDEN, 1), MLP(OBS + ACT, HIDDEN, 1)
    return q, m1, m2


def _separate(m1: MLP, m2: MLP, obs: torch.Tensor, act: torch.Tensor):
    x = torch.cat([obs, act], -1)
    return m1(x).squeeze(-1), m2(x).squeeze(-1)


def _assert_same(a: torch.Tensor, b: torch.Tensor, exact: bool) -> None:
    if exact:
        assert torch.equal(a, b)
    else:
        torch.testing.assert_close(a.float(), b.float(), rtol=2e-2, atol=2e-2)


def test_init_is_that_of_two_separate_mlps() -> None:
    q, m1, m2 = _pair()
    assert [p.shape for p in q.parameters()] == [
        (2, 64, 37), (2, 64), (2, 32, 64), (2, 32), (2, 1, 32), (2, 1)
    ]  # fmt: skip
    for i in range(3):
        w, b = q.layer(i)
        for k, m in enumerate((m1, m2)):
            assert torch.equal(w[k], m.layers[i].weight)
            assert torch.equal(b[k], m.layers[i].bias)
    assert not torch.equal(q.weight0[0], q.weight0[1])


def test_fp32_forward_equals_separate_networks_exactly() -> None:
    q, m1, m2 = _pair()
    obs, act = torch.randn(64, OBS), torch.rand(64, ACT) * 2 - 1
    for a, b in zip(q(obs, act), _separate(m1, m2, obs, act)):
        assert a.shape == (64,)
        assert torch.equal(a, b)


def test_bf16_batched_forward_and_gradients_equal_separate_networks() -> None:
    exact = _has_amx()
    q, m1, m2 = _pair(1)
    obs = torch.randn(128, OBS)
    act_a = (torch.rand(128, ACT) * 2 - 1).requires_grad_()
    act_b = act_a.detach().clone().requires_grad_()
    target = torch.randn(128)

    def loss(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
        q1, q2 = q1.float(), q2.float()
        return F.mse_loss(q1, target) + F.mse_loss(q2, target) - torch.min(q1, q2).mean()

    with torch.autocast("cpu", dtype=torch.bfloat16):
        qa = q(obs, act_a)
        qb = _separate(m1, m2, obs, act_b)
    for a, b in zip(qa, qb):
        _assert_same(a, b, exact)
    loss(*qa).backward()
    loss(*qb).backward()
    _assert_same(act_a.grad, act_b.grad, exact)
    for i in range(3):
        w, b = q.layer(i)
        for k, m in enumerate((m1, m2)):
            _assert_same(w.grad[k], m.layers[i].weight.grad, exact)
            _assert_same(b.grad[k], m.layers[i].bias.grad, exact)


def test_no_grad_bf16_fused_path_equals_autocast() -> None:
    q, _, _ = _pair(2)
    obs, act = torch.randn(96, OBS), torch.rand(96, ACT)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        on = q(obs, act)
        with fused.enabled(False):
            off = q(obs, act)
    for a, b in zip(on, off):
        assert a.dtype == torch.bfloat16
        assert torch.equal(a, b)


def _legacy_state(m1: MLP, m2: MLP) -> dict[str, torch.Tensor]:
    return {f"q{k}.{name}": v for k, m in ((1, m1), (2, m2)) for name, v in m.state_dict().items()}


def test_pre_stacking_checkpoint_loads() -> None:
    _, m1, m2 = _pair(3)
    q = TwinQ(OBS, ACT, HIDDEN)
    q.load_state_dict(_legacy_state(m1, m2))
    obs, act = torch.randn(16, OBS), torch.rand(16, ACT)
    for a, b in zip(q(obs, act), _separate(m1, m2, obs, act)):
        assert torch.equal(a, b)
    with pytest.raises(RuntimeError, match="Missing key"):
        TwinQ(OBS, ACT, HIDDEN).load_state_dict({"q1.layers.0.weight": m1.layers[0].weight})


def test_pre_stacking_optimizer_state_converts_exactly() -> None:
    """Adam over the 12 separate tensors, converted, continues exactly as Adam over the 6
    stacked ones would (same moments, same step)."""
    q, m1, m2 = _pair(4)
    old_params = [*m1.parameters(), *m2.parameters()]
    old_opt = torch.optim.Adam(old_params, lr=1e-2, weight_decay=1e-6)
    new_opt = torch.optim.Adam(q.parameters(), lr=1e-2, weight_decay=1e-6)
    obs, act = torch.randn(32, OBS), torch.rand(32, ACT)

    def step(opt: torch.optim.Optimizer, outputs) -> None:
        opt.zero_grad()
        sum(y.square().sum() for y in outputs).backward()
        opt.step()

    for _ in range(3):
        step(old_opt, _separate(m1, m2, obs, act))
    new_opt.load_state_dict(stack_legacy_critic_opt_state(old_opt.state_dict(), 3))
    q.load_state_dict(_legacy_state(m1, m2))
    for _ in range(2):
        step(old_opt, _separate(m1, m2, obs, act))
        step(new_opt, q(obs, act))
    assert new_opt.state_dict()["state"][0]["step"] == 5
    for i in range(3):
        w, _ = q.layer(i)
        for k, m in enumerate((m1, m2)):
            torch.testing.assert_close(w[k], m.layers[i].weight, rtol=0, atol=1e-7)
    assert stack_legacy_critic_opt_state(new_opt.state_dict(), 3) == new_opt.state_dict()
