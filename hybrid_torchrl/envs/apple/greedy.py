"""The greedy Apple-game policy: straight or diagonal moves toward the apple, the optimum."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from hybrid_torchrl.envs.apple.game import REST, STATE_DIM, AppleGameConfig


def cell_offsets(state: torch.Tensor, config: AppleGameConfig) -> tuple[torch.Tensor, ...]:
    """Apple minus player, in cells, from compact state vectors.

    Args:
        state: float ``[*B, STATE_DIM]`` state vectors.
        config: the rules the states come from (arena size).

    Returns:
        ``(dx, dy, present)``: int64 ``[*B]`` offsets and bool ``[*B]`` apple-present flags.
    """
    if state.shape[-1] != STATE_DIM:
        raise ValueError(
            f"state must end with a dimension of {STATE_DIM}, got {tuple(state.shape)}"
        )
    dx = ((state[..., 2] - state[..., 0]) * (config.width - 1)).round().to(torch.int64)
    dy = ((state[..., 3] - state[..., 1]) * (config.height - 1)).round().to(torch.int64)
    return dx, dy, state[..., 4] > 0.5


def greedy_actions(state: torch.Tensor, config: AppleGameConfig | None = None) -> torch.Tensor:
    """The greedy action for each state: one step (diagonal if need be) toward the apple.

    Moving by ``(sign(dx), sign(dy))`` each tick reaches the apple in ``max(|dx|, |dy|)`` ticks,
    the fewest possible, so no policy takes more apples. With no apple present it rests.

    Args:
        state: float ``[*B, STATE_DIM]`` state vectors.
        config: rules (default :class:`AppleGameConfig()`).

    Returns:
        int64 ``[*B]`` action indices.
    """
    config = AppleGameConfig() if config is None else config
    dx, dy, present = cell_offsets(state, config)
    action = 3 * (dy.sign() + 1) + (dx.sign() + 1)
    return torch.where(present, action, torch.full_like(action, REST))


class GreedyApplePolicy(TensorDictModuleBase):
    """Greedy Apple-game policy as a tensordict module: reads ``"state"``, writes ``"action"``.

    Works for any batch shape; stateless.

    Args:
        config: rules the states come from (default :class:`AppleGameConfig()`).
        state_key: key of the compact state.
        action_key: key the action is written to.

    Examples:
        >>> from hybrid_torchrl.envs.apple import AppleGameEnv
        >>> env = AppleGameEnv((4,), obs_type="state", seed=0)
        >>> rollout = env.rollout(150, GreedyApplePolicy())
    """

    def __init__(
        self,
        config: AppleGameConfig | None = None,
        *,
        state_key: str = "state",
        action_key: str = "action",
    ) -> None:
        super().__init__()
        self.config = AppleGameConfig() if config is None else config
        self.in_keys = [state_key]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        state = tensordict.get(self.in_keys[0])
        tensordict.set(self.out_keys[0], greedy_actions(state, self.config))
        return tensordict
