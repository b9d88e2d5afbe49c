"""Networks: MELA equals the literal eq. 4-5 blend, MoE blends outputs, slots load exactly."""

from __future__ import annotations

import math

import pytest
import torch

from melacli.env import layout
from melacli.nets import ARCHITECTURES, ExpertMLP, MelaActor, MoeActor, TwinQ, build_actor

pytestmark = pytest.mark.usefixtures("one_torch_thread")


SMALL = {"n_experts": 4, "expert_hidden": (32, 16), "gate_hidden": (16, 16)}


def _randomise(module: torch.nn.Module, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=g) * 0.5)


def _obs(batch: int = 32, seed: int = 0) -> torch.Tensor:
    return torch.randn(batch, layout.OBS_DIM, generator=torch.Generator().manual_seed(seed))


def test_mela_forward_equals_literal_blend() -> None:
    actor = build_actor("mela", seed=0, **SMALL)
    assert isinstance(actor, MelaActor)
    _randomise(actor, 1)
    obs = _obs()
    fast, literal = actor(obs), actor.literal_forward(obs)
    torch.testing.assert_close(fast.mean, literal.mean, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fast.log_std, literal.log_std, atol=1e-5, rtol=1e-5)
    assert fast.gate is not None and fast.gate.shape == (32, 4)
    torch.testing.assert_close(fast.gate.sum(-1), torch.ones(32))


def test_mela_literal_blend_by_hand_for_paper_sizes() -> None:
    """Eq. 4-5 written out with explicit loops over the experts, 8 experts of 2x256."""
    actor = build_actor("mela", seed=3)
    obs = _obs(4)
    alpha = actor.gate_weights(obs)
    x = obs[:, layout.EXPERT_SLICE]
    bank = actor.experts
    for b in range(obs.shape[0]):
        h = x[b]
        for i in range(bank.n_layers):
            w = sum(alpha[b, n] * bank.weights[i][n] for n in range(8))
            bias = sum(alpha[b, n] * bank.biases[i][n] for n in range(8))
            h = h @ w + bias
            if i < bank.n_layers - 1:
                h = torch.relu(h)
        out = actor(obs[b : b + 1])
        torch.testing.assert_close(out.mean[0], h[:12], atol=1e-5, rtol=1e-5)


def test_moe_forward_equals_weighted_sum_of_expert_outputs() -> None:
    actor = build_actor("moe", seed=0, **SMALL)
    assert isinstance(actor, MoeActor)
    _randomise(actor, 2)
    obs = _obs()
    alpha = actor.gate_weights(obs)
    x = obs[:, layout.EXPERT_SLICE]
    blended = sum(alpha[:, n : n + 1] * actor.experts.expert(n)(x) for n in range(4))
    mean, log_std = actor.split_output(blended)
    out = actor(obs)
    torch.testing.assert_close(out.mean, mean, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(out.log_std, log_std, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("arch", ["mela", "moe"])
def test_one_hot_gate_reproduces_the_selected_expert(arch: str) -> None:
    actor = build_actor(arch, seed=0, **SMALL)
    _randomise(actor.experts, 4)
    obs = _obs()
    x = obs[:, layout.EXPERT_SLICE]
    one_hot = torch.zeros(32, 4)
    one_hot[:, 2] = 1.0
    if arch == "mela":
        out = actor.experts.blended_forward(x, one_hot)
    else:
        out = torch.einsum("bn,nbo->bo", one_hot, actor.experts.all_outputs(x))
    torch.testing.assert_close(out, actor.experts.expert(2)(x), atol=1e-5, rtol=1e-5)


def test_load_expert_copies_exactly_into_its_slot() -> None:
    actor = build_actor("mela", seed=0, **SMALL)
    before = [w.detach().clone() for w in actor.experts.weights]
    mlp = ExpertMLP(layout.EXPERT_DIM, layout.ACT_DIM, (32, 16))
    _randomise(mlp, 5)
    actor.load_expert(1, mlp)
    for i, layer in enumerate(mlp.layers):
        assert torch.equal(actor.experts.weights[i][1], layer.weight.T)
        assert torch.equal(actor.experts.biases[i][1], layer.bias)
        for n in (0, 2, 3):
            assert torch.equal(actor.experts.weights[i][n], before[i][n])
    x = _obs()[:, layout.EXPERT_SLICE]
    assert torch.equal(actor.experts.expert(1)(x), mlp(x))
    with pytest.raises(ValueError):
        actor.load_expert(0, ExpertMLP(layout.EXPERT_DIM, layout.ACT_DIM, (32, 32)))
    with pytest.raises(IndexError):
        actor.load_expert(4, mlp)


def test_with_inputs_moves_columns_and_zeroes_new_inputs() -> None:
    """A 23-input expert widened to read the goal too (entries 23-24) keeps its outputs for any
    goal; its first layer holds the old columns in order and zeros for the two new ones."""
    from melacli.nets.mlp import with_inputs

    mlp = ExpertMLP(layout.EXPERT_DIM, layout.ACT_DIM, (32, 16))
    _randomise(mlp, 3)
    src, dst = list(range(23)), list(range(25))
    wide = with_inputs(mlp, src, dst)
    w_old, w_new = mlp.layers[0].weight, wide.layers[0].weight
    assert w_new.shape == (32, 25)
    assert torch.equal(w_new[:, :23], w_old) and torch.all(w_new[:, 23:] == 0)
    obs = _obs(16)
    torch.testing.assert_close(wide(obs), mlp(obs[:, :23]), atol=1e-6, rtol=1e-6)
    # a reordering subset: entries 0-11 and 21-22 (joints and phase) into all 25
    sub = list(range(12)) + [21, 22]
    small = ExpertMLP(len(sub), layout.ACT_DIM, (8,))
    _randomise(small, 4)
    moved = with_inputs(small, sub, dst)
    torch.testing.assert_close(moved(obs), small(obs[:, sub]), atol=1e-6, rtol=1e-6)
    with pytest.raises(ValueError, match="lack"):
        with_inputs(mlp, src, list(range(12)))


def test_with_inputs_holds_dropped_inputs_at_fixed_values() -> None:
    """A 25-input expert (it saw a goal ahead) narrowed to the 23 entries without the goal,
    with the goal held at (2, 0): the copy computes what the expert computes with the goal at
    (2, 0) whatever else the observation holds; without values for the goal it is refused."""
    from melacli.nets.mlp import with_inputs

    mlp = ExpertMLP(25, layout.ACT_DIM, (32, 16))
    _randomise(mlp, 5)
    held = layout.goal_ahead(2.0)
    assert held == {23: 2.0, 24: 0.0}
    narrow = with_inputs(mlp, list(range(25)), list(range(23)), held)
    assert narrow.layers[0].weight.shape == (32, 23)
    obs = _obs(16)
    on_course = obs.clone()
    on_course[:, 23], on_course[:, 24] = 2.0, 0.0
    torch.testing.assert_close(narrow(obs[:, :23]), mlp(on_course), atol=1e-5, rtol=1e-5)
    assert not torch.allclose(narrow(obs[:, :23]), mlp(obs))  # the goal mattered
    with pytest.raises(ValueError, match="lack"):
        with_inputs(mlp, list(range(25)), list(range(23)))
    assert layout.goal_ahead(0.0) is None


def test_load_expert_with_a_narrower_source_index() -> None:
    """A MELA actor whose experts see the goal takes stage-1 experts that did not: the slot
    computes the stage-1 expert's outputs whatever the goal."""
    wide = build_actor("mela", seed=0, expert_index=list(range(25)), **SMALL)
    expert = build_actor("expert", seed=7, expert_hidden=(32, 16))
    wide.load_expert(2, expert.net, expert.expert_in.indices)
    obs = _obs()
    one_hot = torch.zeros(32, 4)
    one_hot[:, 2] = 1.0
    out = wide.experts.blended_forward(wide.expert_in(obs), one_hot)
    mean, _ = wide.split_output(out)
    torch.testing.assert_close(mean, expert(obs).mean, atol=1e-6, rtol=1e-6)
    with pytest.raises(ValueError):  # without the index the shapes do not fit
        wide.load_expert(2, expert.net)


def test_stage1_expert_actor_transfers_into_mela() -> None:
    """A stage-1 'expert' actor's network loads into a slot; one-hot gate then matches it."""
    expert = build_actor("expert", seed=7, expert_hidden=(32, 16))
    mela = build_actor("mela", seed=0, **SMALL)
    mela.load_expert(3, expert.net)
    obs = _obs()
    one_hot = torch.zeros(32, 4)
    one_hot[:, 3] = 1.0
    out = mela.experts.blended_forward(obs[:, layout.EXPERT_SLICE], one_hot)
    mean, log_std = mela.split_output(out)
    ref = expert(obs)
    torch.testing.assert_close(mean, ref.mean, atol=1e-6, rtol=1e-6)
    torch.testing.assert_close(log_std, ref.log_std, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("arch", ARCHITECTURES)
def test_shapes_bounds_and_initial_log_std(arch: str) -> None:
    actor = build_actor(arch, seed=0, **({} if arch == "expert" else SMALL))
    obs = _obs(16)
    mean, log_std, gate = actor(obs)
    assert mean.shape == (16, 12) and log_std.shape == (16, 12)
    assert (gate is None) == (arch == "expert")
    # initial sigma just below the 0.5 upper bound
    assert torch.all(log_std <= math.log(0.5)) and torch.all(log_std > math.log(0.45))
    _randomise(actor, 6)
    with torch.no_grad():
        _, log_std, _ = actor(obs * 100)
    assert torch.all(log_std >= math.log(0.2)) and torch.all(log_std <= math.log(0.5))


def test_build_actor_spec_rebuilds_and_seed_fixes_weights() -> None:
    a = build_actor("mela", seed=11, **SMALL)
    b = build_actor(**a.spec, seed=11)
    for pa, pb in zip(a.parameters(), b.parameters(), strict=True):
        assert torch.equal(pa, pb)
    assert a.spec["gate_index"] == layout.GATE_INDEX.tolist()
    with pytest.raises(ValueError, match="unknown actor"):
        build_actor("transformer")


def test_twin_q_shapes_and_independence() -> None:
    q = TwinQ(25, 12, (16, 16))
    q1, q2 = q(_obs(8), torch.zeros(8, 12))
    assert q1.shape == (8,) and q2.shape == (8,)
    assert not torch.equal(q1, q2)
