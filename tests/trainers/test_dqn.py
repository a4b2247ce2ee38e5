"""The DQN teacher's config and replay buffer (its training runs in the reproduce tests)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.trainers.dqn import DQNConfig, make_replay_buffer


def _transitions(rewards: list[float]) -> TensorDict:
    n = len(rewards)
    return TensorDict(
        {
            "observation": torch.arange(n, dtype=torch.float32),
            "next": {"reward": torch.tensor(rewards).unsqueeze(-1)},
        },
        [n],
    )


def test_reward_clip_clips_what_the_learner_samples_and_keeps_the_real_rewards():
    buffer = make_replay_buffer(DQNConfig(buffer_size=8, batch_size=64, reward_clip=1.0), "cpu")
    buffer.extend(_transitions([100.0, 20.0, 0.0, -5.0, 0.5]))
    sample = buffer.sample()
    real = torch.tensor([100.0, 20.0, 0.0, -5.0, 0.5])
    expected = real.clamp(-1, 1)[sample["observation"].long()]
    torch.testing.assert_close(sample["next", "reward"].reshape(-1), expected)
    assert set(sample["next", "reward"].unique().tolist()) <= {-1.0, 0.0, 0.5, 1.0}
    torch.testing.assert_close(buffer.storage[:5]["next", "reward"].reshape(-1), real)


def test_without_reward_clip_the_learner_sees_the_real_rewards():
    buffer = make_replay_buffer(DQNConfig(buffer_size=8, batch_size=32), "cpu")
    buffer.extend(_transitions([100.0, 20.0]))
    assert set(buffer.sample()["next", "reward"].reshape(-1).tolist()) <= {100.0, 20.0}


def test_bad_reward_clip_is_refused_naming_the_key():
    with pytest.raises(ValueError, match="dqn.reward_clip must be >= 0"):
        DQNConfig(reward_clip=-1.0)
