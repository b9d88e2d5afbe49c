"""The CPU bf16 fused forward (no gradients) gives autocast's numbers bit for bit."""

from __future__ import annotations

import pytest
import torch

from melacli.nets import MLP, TwinQ, build_actor, fused
from melacli.train.sac import SAC, SACConfig

pytestmark = pytest.mark.skipif(not fused._AVAILABLE, reason="oneDNN not available")


@pytest.mark.parametrize("hidden", [(256, 256), (64,), (32, 48, 16)])
def test_fused_forward_equals_autocast_bitwise(hidden: tuple[int, ...]) -> None:
    torch.manual_seed(0)
    net = MLP(23, hidden, 24)
    x = torch.randn(300, 23)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        with fused.enabled(False):
            assert not fused.applies(x)
            plain = net(x)
        assert fused.applies(x)
        fast = net(x)
        strided = net(torch.randn(300, 30)[:, 3:26])  # a non-contiguous slice works too
    assert plain.dtype == fast.dtype == strided.dtype == torch.bfloat16
    assert torch.equal(plain, fast)
    assert strided.shape == (300, 24)


def test_fused_only_without_grad_and_under_autocast() -> None:
    torch.manual_seed(1)
    q = TwinQ(25, 12, (64, 64))
    obs = torch.randn(50, 25)
    act = torch.randn(50, 12, requires_grad=True)
    assert not fused.applies(obs)  # gradients on
    with torch.no_grad():
        assert not fused.applies(obs)  # no autocast: the fp32 path
        assert q(obs, act)[0].dtype == torch.float32
        with torch.autocast("cpu", dtype=torch.float16):
            assert not fused.applies(obs)  # only bf16
    with torch.autocast("cpu", dtype=torch.bfloat16):
        q1, q2 = q(obs, act)
    (q1.float() + q2.float()).sum().backward()
    assert act.grad is not None and act.grad.abs().sum() > 0


def test_sac_updates_identical_with_and_without_fusion() -> None:
    def run(on: bool) -> SAC:
        cfg = SACConfig(batch_size=64, autocast_bf16=True, smoothing_coef=0.2)
        sac = SAC(cfg, build_actor("expert", seed=0), seed=0)
        g = torch.Generator().manual_seed(3)
        with fused.enabled(on):
            for _ in range(4):
                batch = {
                    "obs": torch.randn(64, 25, generator=g),
                    "action": torch.rand(64, 12, generator=g) * 2 - 1,
                    "reward": torch.rand(64, generator=g),
                    "next_obs": torch.randn(64, 25, generator=g),
                    "done": torch.zeros(64),
                }
                sac.update(batch)
        return sac

    a, b = run(False), run(True)
    for pa, pb in zip(
        [*a.actor.parameters(), *a.critic.parameters(), a.log_alpha],
        [*b.actor.parameters(), *b.critic.parameters(), b.log_alpha],
    ):
        assert torch.equal(pa, pb)
