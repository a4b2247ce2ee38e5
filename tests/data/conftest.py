"""Shared helpers for the dataset tests: deterministic synthetic episodes."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.data import ExpertDataset


def synthetic_episode(length: int, seed: int, *, extras: bool = False) -> TensorDict:
    """Returns a finished episode of ``length`` steps whose values depend only on ``seed``."""
    generator = torch.Generator().manual_seed(seed)
    observations = torch.randn(length + 1, 4, generator=generator)
    done = torch.zeros(length, 1, dtype=torch.bool)
    done[-1] = True
    data = {
        "observation": observations[:-1],
        "action": torch.randint(0, 3, (length,), generator=generator),
        "next": {
            "observation": observations[1:],
            "reward": torch.randn(length, 1, generator=generator),
            "done": done,
            "terminated": done.clone(),
            "truncated": torch.zeros(length, 1, dtype=torch.bool),
        },
    }
    if extras:
        data["teacher_action_value"] = torch.randn(length, 3, generator=generator)
        data["pixels"] = torch.randint(
            0, 256, (length, 2, 5, 5), dtype=torch.uint8, generator=generator
        )
    return TensorDict(data, batch_size=[length])


@pytest.fixture
def make_episode() -> Callable[..., TensorDict]:
    return synthetic_episode


@pytest.fixture
def small_dataset(tmp_path: Path) -> Path:
    """A dataset of three episodes (lengths 5, 6, 7) with extra keys, source ``rl_expert``."""
    path = tmp_path / "small"
    with ExpertDataset.writer(
        path, source="rl_expert", env_id="Toy-v1", policy_id="dqn-7"
    ) as writer:
        for index in range(3):
            writer.add_episode(synthetic_episode(5 + index, seed=index, extras=True))
    return path
