"""What a trainer does to each collected batch that torchrl's env transforms would do per step."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["EpisodeRewardSum"]


class EpisodeRewardSum:
    """torchrl's :class:`~torchrl.envs.transforms.RewardSum` applied to collected batches instead
    of at every env step.

    Writes at ``out_key`` the running sum of ``in_key`` since the episode began, as RewardSum
    writes ``("next", "episode_reward")``: on a step where ``done_key`` is true it is the
    episode's return. An episode still running at the end of a batch carries its sum over to the
    next call, so every episode is summed whole; the first call starts every env at a new
    episode (as a collector's first batch does). A RewardSum layer costs a ``TransformedEnv``
    step on every env step (more than a MuJoCo simulation step on one env); this is one pass per
    batch.

    Batches have shape ``[T]`` or ``[N, T]`` (time last, one row per env): the rows of successive
    batches must be the same envs, as the single-process collector gives them (not an
    asynchronous multi-process collector, whose batches come from whichever worker is ready).
    The sums accumulate in float64 and are stored in the reward's dtype.

    Args:
        in_key: the per-step reward. Default ``("next", "reward")``.
        out_key: where the running sum goes. Default ``("next", "episode_reward")``.
        done_key: the end-of-episode flag. Default ``("next", "done")``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> sums = EpisodeRewardSum()
        >>> def batch(rewards, dones):
        ...     return TensorDict({"next": {
        ...         "reward": torch.tensor(rewards).unsqueeze(-1),
        ...         "done": torch.tensor(dones).unsqueeze(-1)}}, batch_size=[len(rewards)])
        >>> sums(batch([1.0, 2.0, 3.0], [False, True, False]))["next", "episode_reward"].squeeze(-1)
        tensor([1., 3., 3.])
        >>> sums(batch([4.0, 5.0], [True, False]))["next", "episode_reward"].squeeze(-1)
        tensor([7., 5.])
    """

    def __init__(
        self,
        *,
        in_key: NestedKey = ("next", "reward"),
        out_key: NestedKey = ("next", "episode_reward"),
        done_key: NestedKey = ("next", "done"),
    ) -> None:
        self.in_key, self.out_key, self.done_key = in_key, out_key, done_key
        self._carry: torch.Tensor | None = None

    def reset(self) -> None:
        """Forgets the unfinished sums: the next batch starts every env at a new episode."""
        self._carry = None

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        shape = batch.batch_size
        if len(shape) not in (1, 2):
            raise ValueError(
                f"EpisodeRewardSum expects a batch of shape [T] or [N, T], got {list(shape)}"
            )
        reward = batch.get(self.in_key)
        steps = shape[-1]
        rows = reward.reshape(-1, steps).to(torch.float64)
        done = batch.get(self.done_key).reshape(rows.shape).bool()
        if self._carry is None or self._carry.shape[0] != rows.shape[0]:
            self._carry = rows.new_zeros(rows.shape[0])
        carry = self._carry.to(rows.device)
        # Per row: the cumulative sum with the carried sum in front, restarted after each done
        # step by subtracting the cumulative sum at the episode's start.
        cumulative = torch.cat([carry.unsqueeze(-1), rows], dim=-1).cumsum(-1)
        starts = torch.zeros_like(done)
        starts[:, 1:] = done[:, :-1]
        index = torch.arange(steps, device=rows.device).expand_as(done)
        # the step each step's episode started at (0 until the first done: the episode that
        # began before the batch, whose sum so far is the carried one in cumulative[0])
        last_start = torch.where(starts, index, 0).cummax(-1).values
        base = torch.where(last_start > 0, cumulative.gather(-1, last_start), 0.0)
        sums = cumulative[:, 1:] - base
        self._carry = torch.where(done[:, -1], 0.0, sums[:, -1])
        batch.set(self.out_key, sums.reshape(reward.shape).to(reward.dtype))
        return batch
