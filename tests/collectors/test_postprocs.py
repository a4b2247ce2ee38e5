"""EpisodeRewardSum: torchrl's RewardSum, taken per collected batch."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.collectors import EpisodeRewardSum


def _batch(rewards: torch.Tensor, dones: torch.Tensor) -> TensorDict:
    return TensorDict(
        {"next": {"reward": rewards.unsqueeze(-1), "done": dones.unsqueeze(-1)}},
        batch_size=rewards.shape,
    )


def _by_hand(rewards: torch.Tensor, dones: torch.Tensor) -> list[list[float]]:
    """RewardSum's recursion, step by step in float64, along each whole row."""
    out = []
    for row_rewards, row_dones in zip(rewards.tolist(), dones.tolist(), strict=True):
        total, row = 0.0, []
        for reward, done in zip(row_rewards, row_dones, strict=True):
            total += reward
            row.append(total)
            if done:
                total = 0.0
        out.append(row)
    return out


@pytest.mark.parametrize("rows", [None, 3])
def test_episode_sums_match_reward_sum_across_batches(rows):
    generator = torch.Generator().manual_seed(0)
    length, steps = 60, 16
    shape = (length,) if rows is None else (rows, length)
    rewards = torch.randn(shape, generator=generator, dtype=torch.float64)
    dones = torch.rand(shape, generator=generator) < 0.15
    dones[..., 20:40] = False  # an episode longer than a batch
    expected = torch.tensor(
        _by_hand(rewards.reshape(-1, length), dones.reshape(-1, length)), dtype=torch.float64
    )
    sums = EpisodeRewardSum()
    got = []
    for start in range(0, length - steps + 1, steps):
        cut = (..., slice(start, start + steps))
        batch = sums(_batch(rewards[cut].float(), dones[cut]))
        got.append(batch.get(("next", "episode_reward")).squeeze(-1).reshape(-1, steps))
    got = torch.cat(got, dim=-1)
    covered = got.shape[-1]
    torch.testing.assert_close(got.double(), expected[:, :covered], rtol=1e-5, atol=1e-5)
    assert got.dtype == torch.float32


def test_reset_starts_every_env_at_a_new_episode():
    sums = EpisodeRewardSum()
    sums(_batch(torch.ones(4), torch.zeros(4, dtype=torch.bool)))
    again = sums(_batch(torch.ones(2), torch.zeros(2, dtype=torch.bool)))
    assert again.get(("next", "episode_reward")).squeeze(-1).tolist() == [5.0, 6.0]
    sums.reset()
    fresh = sums(_batch(torch.ones(2), torch.zeros(2, dtype=torch.bool)))
    assert fresh.get(("next", "episode_reward")).squeeze(-1).tolist() == [1.0, 2.0]


def test_batches_without_a_time_dimension_are_refused():
    batch = TensorDict({"next": {"reward": torch.ones(1), "done": torch.ones(1, dtype=torch.bool)}})
    with pytest.raises(ValueError, match=r"shape \[T\] or \[N, T\]"):
        EpisodeRewardSum()(batch)
