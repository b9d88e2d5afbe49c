"""Replay buffer: circular overwrite, sampling from the filled part, exact state round trip."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from melacli.train.replay import ReplayBuffer


def _fill(buf: ReplayBuffer, start: int, k: int) -> None:
    ids = np.arange(start, start + k, dtype=np.float32)
    buf.add_batch(
        obs=np.repeat(ids[:, None], buf.obs_dim, 1),
        action=np.repeat(ids[:, None], buf.act_dim, 1),
        reward=ids,
        next_obs=np.repeat(ids[:, None] + 0.5, buf.obs_dim, 1),
        done=(ids % 2 == 0),
    )


def test_circular_overwrite_keeps_the_newest() -> None:
    buf = ReplayBuffer(10, obs_dim=3, act_dim=2)
    _fill(buf, 0, 7)
    assert len(buf) == 7
    _fill(buf, 7, 6)  # 13 written, capacity 10: ids 3..12 remain
    assert len(buf) == 10 and buf.ptr == 3
    assert sorted(buf.data["reward"].tolist()) == list(range(3, 13))
    assert buf.data["reward"][:3].tolist() == [10, 11, 12]
    _fill(buf, 13, 25)  # more than the capacity at once
    assert sorted(buf.data["reward"].tolist()) == list(range(28, 38))


def test_sampling_stays_in_the_filled_part_and_rows_stay_aligned() -> None:
    buf = ReplayBuffer(100, obs_dim=3, act_dim=2, seed=1)
    _fill(buf, 0, 5)
    batch = buf.sample(256)
    r = batch["reward"].numpy()
    assert set(r.tolist()) <= set(range(5)) and len(set(r.tolist())) == 5
    assert batch["obs"].shape == (256, 3) and batch["done"].shape == (256,)
    np.testing.assert_array_equal(batch["obs"][:, 0].numpy(), r)
    np.testing.assert_array_equal(batch["next_obs"][:, 2].numpy(), r + 0.5)
    np.testing.assert_array_equal(batch["done"].numpy(), (r % 2 == 0).astype(np.float32))


def test_state_round_trip_gives_the_same_next_samples(tmp_path) -> None:
    buf = ReplayBuffer(20, obs_dim=3, act_dim=2, seed=2)
    _fill(buf, 0, 27)
    buf.sample(8)
    state = buf.state_dict()
    np.savez(tmp_path / "replay.npz", **{k: v for k, v in state.items() if k != "rng"})
    loaded = dict(np.load(tmp_path / "replay.npz"))
    loaded["rng"] = state["rng"]
    other = ReplayBuffer(20, obs_dim=3, act_dim=2, seed=99)
    other.load_state_dict(loaded)
    for _ in range(3):
        a, b = buf.sample(16), other.sample(16)
        for k in a:
            assert np.array_equal(a[k].numpy(), b[k].numpy())
    _fill(buf, 27, 4)
    _fill(other, 27, 4)
    assert np.array_equal(buf.data["reward"], other.data["reward"])


def test_errors() -> None:
    buf = ReplayBuffer(4, obs_dim=3, act_dim=2)
    with pytest.raises(ValueError, match="empty"):
        buf.sample(1)
    with pytest.raises(ValueError, match="rows"):
        buf.add_batch(np.zeros((2, 3)), np.zeros((3, 2)), np.zeros(2), np.zeros((2, 3)), [0, 0])
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(5, 3, 2).load_state_dict(buf.state_dict())


def test_a_drawn_batch_is_a_copy_and_matches_the_drawn_indices() -> None:
    """The trainer draws the next batches while new transitions are added (and, once the buffer
    is full, overwrite old ones): a drawn batch must not change."""
    buf = ReplayBuffer(10, obs_dim=3, act_dim=2, seed=4)
    _fill(buf, 0, 10)
    twin = np.random.default_rng(4)
    idx = twin.integers(0, 10, size=32)
    batch = buf.sample(32)
    np.testing.assert_array_equal(batch["reward"].numpy(), idx.astype(np.float32))
    before = {k: v.clone() for k, v in batch.items()}
    _fill(buf, 100, 10)  # overwrites every row
    for k in batch:
        assert torch.equal(batch[k], before[k])
    assert buf.sample(4)["reward"].min().item() >= 100


def test_extend_from_state_appends_oldest_first_and_keeps_the_newest() -> None:
    """A wrapped buffer's transitions move to another buffer in the order they were added:
    into a smaller one the newest survive, into a larger one all of them, then new ones follow."""
    src = ReplayBuffer(5, obs_dim=3, act_dim=2)
    _fill(src, 0, 7)  # wrapped: holds ids 2..6, the oldest (2) at ptr 2
    state = src.state_dict(copy=False)
    small = ReplayBuffer(3, obs_dim=3, act_dim=2)
    assert small.extend_from_state(state) == 3
    oldest_first = np.roll(small.data["reward"], -small.ptr)  # a full buffer: oldest at ptr
    assert oldest_first.tolist() == [4, 5, 6] and len(small) == 3
    big = ReplayBuffer(10, obs_dim=3, act_dim=2, seed=3)
    rng_before = big.rng.bit_generator.state
    assert big.extend_from_state(state) == 5
    assert big.data["reward"][:5].tolist() == [2, 3, 4, 5, 6] and len(big) == 5
    assert big.data["next_obs"][:5, 0].tolist() == [2.5, 3.5, 4.5, 5.5, 6.5]
    assert big.rng.bit_generator.state == rng_before
    _fill(big, 7, 2)
    assert big.data["reward"][:7].tolist() == [2, 3, 4, 5, 6, 7, 8]
    with pytest.raises(ValueError, match="obs"):
        ReplayBuffer(4, obs_dim=4, act_dim=2).extend_from_state(state)
