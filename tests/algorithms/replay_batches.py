"""A replay batch of random transitions, as the TD losses' tests feed them."""

from __future__ import annotations

import torch
from tensordict import TensorDict


def replay_batch(action: torch.Tensor, *, obs_key: str, n_step: bool) -> TensorDict:
    """``len(action)`` transitions of 6-number observations at ``obs_key``, with ``action``,
    rewards of scale 3 and about 30 % terminal steps; with ``n_step`` the
    ``steps_to_next_obs`` (1 to 3) that torchrl's ``MultiStepTransform`` writes."""
    size = action.shape[0]
    terminated = torch.rand(size, 1) < 0.3
    batch = TensorDict(
        {
            obs_key: torch.randn(size, 6),
            "action": action,
            "next": {
                obs_key: torch.randn(size, 6),
                "reward": torch.randn(size, 1) * 3,
                "done": terminated.clone(),
                "terminated": terminated,
                "truncated": torch.zeros_like(terminated),
            },
        },
        [size],
    )
    if n_step:
        batch["steps_to_next_obs"] = torch.randint(1, 4, (size, 1))
    return batch
