"""Trainer hooks that log episode scores and discriminator diagnostics.

Both hooks follow torchrl's :class:`~torchrl.trainers.TrainerHookBase` contract: ``register(trainer)``
attaches them to a :class:`~torchrl.trainers.Trainer` at their natural stage, and the dict they
return is logged by the Trainer through ``trainer.logger`` (so ``Trainer(log_interval=...)``
controls how often). They are also plain callables usable without a Trainer:

    >>> from hybrid_torchrl.trainers.hooks import ScoreHook
    >>> from tensordict import TensorDict
    >>> import torch
    >>> batch = TensorDict(
    ...     {"next": {"done": torch.tensor([[False], [True]]),
    ...               "episode_reward": torch.tensor([[1.0], [3.0]])}},
    ...     batch_size=[2],
    ... )
    >>> ScoreHook()(batch)["train/score/mean"]
    3.0

Names follow the CleanRL convention used across the project: ``train/score/...`` for returns of
episodes collected during training and ``disc/...`` for the discriminator.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.trainers import TrainerHookBase

if TYPE_CHECKING:
    from torchrl.record.loggers import Logger
    from torchrl.trainers import Trainer

__all__ = ["DiscriminatorAccuracyHook", "ScoreHook"]

# Keys written by torchrl's InitTracker and StepCounter transforms; either one tells whether the
# first step of a row is the first step of an episode.
_IS_INIT_KEY = "is_init"
_STEP_COUNT_KEY = "step_count"
_MASK_KEY = ("collector", "mask")

# Loss terms of MixedGAILLoss that belong to the discriminator (the policy terms are logged by the
# Trainer itself under their own names).
_DISC_LOSS_KEYS = ("loss_discriminator", "loss_gp")
_DISC_DIAGNOSTIC_PREFIX = "disc_"


def _per_step(value: torch.Tensor, batch_shape: torch.Size, key: NestedKey) -> torch.Tensor:
    """Drops the trailing singleton dimensions torchrl keeps on per-step leaves (``[..., 1]``)."""
    ndim = len(batch_shape)
    if value.shape[:ndim] != batch_shape or value.numel() != batch_shape.numel():
        raise ValueError(
            f"{key!r} has shape {tuple(value.shape)}; expected one value per step of the batch, "
            f"i.e. shape {tuple(batch_shape)} or {tuple(batch_shape) + (1,)}."
        )
    return value.reshape(batch_shape)


def _log_to(logger: Logger | None, values: Mapping[str, float], step: int) -> None:
    if logger is None:
        return
    for name, value in values.items():
        logger.log_scalar(name, value, step=step)


def _check_not_trainer_logger(hook: Any, trainer: Trainer) -> None:
    # The Trainer already logs what the hook returns; the same logger twice would double every row.
    if hook.logger is not None and hook.logger is trainer.logger:
        raise ValueError(
            f"{type(hook).__name__} was built with the same logger as the Trainer; every value "
            "would be logged twice. Build the hook with logger=None (the Trainer logs what it "
            "returns) or give it a different logger."
        )


class ScoreHook(TrainerHookBase):
    """Logs max/min/mean/std/count of the scores of episodes completed in a collected batch.

    An episode's score is its total (undiscounted) reward. Episodes are found through the
    ``done_key`` (``("next", "done")``; in torchrl it covers termination and truncation) and
    their scores are read as follows:

    * **With torchrl's** :class:`~torchrl.envs.transforms.RewardSum` (recommended): the running
      episode sum at ``episode_reward_key`` (``("next", "episode_reward")``) on a step where the
      episode is done is its score. This counts every episode that *ends* in the batch, including
      ones that began in an earlier batch.
    * **Fallback, no RewardSum key in the batch**: ``reward_key`` (``("next", "reward")``) is
      summed over the steps of an episode, and only episodes lying *entirely* inside the batch
      are counted. Along each row (the last batch dimension is time) an episode starts right after
      a done step, or at the row's first step if that step is marked as an episode start by
      torchrl's :class:`~torchrl.envs.transforms.InitTracker` (``"is_init"`` true) or
      :class:`~torchrl.envs.transforms.StepCounter` (``"step_count"`` zero). The first episode of
      a row without such a marker began before the batch, so its score is unknown and it is
      skipped.

    Steps whose ``("collector", "mask")`` is false (padding from ``split_trajs=True``) are ignored.
    Batches of shape ``[T]`` and ``[N, T]`` (or more leading dimensions) are accepted. A batch in
    which no episode completes yields an empty dict, so nothing is logged for it (not zeros). The
    std is the population std (``ddof=0``), hence 0 for a single episode rather than NaN.

    Args:
        episode_reward_key: where RewardSum writes the running episode sum.
        reward_key: per-step reward, used only by the fallback.
        done_key: end-of-episode flag.
        prefix: metric names are ``f"{prefix}/max"``, ``/min``, ``/mean``, ``/std``, ``/count``.
        logger: optional torchrl logger the hook writes to itself on every call (for use without a
            Trainer). With a Trainer leave it ``None``: the Trainer logs what the hook returns.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> batch = TensorDict(  # no RewardSum key: rewards are summed, step 0 starts an episode
        ...     {"step_count": torch.tensor([[0], [1], [0]]),
        ...      "next": {"reward": torch.tensor([[1.0], [2.0], [5.0]]),
        ...               "done": torch.tensor([[False], [True], [False]])}},
        ...     batch_size=[3],
        ... )
        >>> ScoreHook()(batch)["train/score/max"]
        3.0

        Inside a Trainer, ``ScoreHook().register(trainer)`` logs at its ``"pre_steps_log"`` stage.
    """

    def __init__(
        self,
        *,
        episode_reward_key: NestedKey = ("next", "episode_reward"),
        reward_key: NestedKey = ("next", "reward"),
        done_key: NestedKey = ("next", "done"),
        prefix: str = "train/score",
        logger: Logger | None = None,
    ) -> None:
        if not isinstance(prefix, str) or not prefix.strip("/"):
            raise ValueError(f"prefix must be a non-empty metric namespace, got {prefix!r}.")
        self.episode_reward_key = episode_reward_key
        self.reward_key = reward_key
        self.done_key = done_key
        self.prefix = prefix.strip("/")
        self.logger = logger
        self.frames_seen = 0
        self._trainer: Trainer | None = None

    def episode_scores(self, batch: TensorDictBase) -> torch.Tensor:
        """Returns the scores of the episodes completed in ``batch`` (see the class docstring).

        Args:
            batch: collected data, batch shape ``[T]`` or ``[..., T]``.

        Returns:
            A 1-D float tensor, one score per completed episode, in row-major step order.
        """
        if not isinstance(batch, TensorDictBase):
            raise ValueError(f"ScoreHook expects a TensorDict batch, got {type(batch).__name__}.")
        if batch.ndim == 0:
            raise ValueError(
                "ScoreHook expects a batch with a time dimension (shape [T] or [N, T]), "
                "got batch_size=[]."
            )
        keys = batch.keys(include_nested=True)
        if self.done_key not in keys:
            raise ValueError(
                f"ScoreHook needs the done key {self.done_key!r} in the batch; it has "
                f"{sorted(map(str, keys))}."
            )
        shape = batch.batch_size
        done = _per_step(batch.get(self.done_key), shape, self.done_key).bool()
        valid = (
            _per_step(batch.get(_MASK_KEY), shape, _MASK_KEY).bool()
            if _MASK_KEY in keys
            else torch.ones_like(done)
        )
        done = done & valid

        if self.episode_reward_key in keys:
            episode_sum = _per_step(
                batch.get(self.episode_reward_key), shape, self.episode_reward_key
            )
            return episode_sum[done].to(torch.float64).reshape(-1)

        if self.reward_key not in keys:
            raise ValueError(
                f"ScoreHook needs {self.episode_reward_key!r} (written by RewardSum) or "
                f"{self.reward_key!r} in the batch; it has neither."
            )
        reward = _per_step(batch.get(self.reward_key), shape, self.reward_key)
        reward = torch.where(valid, reward.to(torch.float64), 0.0)
        first_is_start = self._first_step_is_episode_start(batch, keys)
        num_steps = shape[-1]
        done_rows = done.reshape(-1, num_steps)
        reward_rows = reward.reshape(-1, num_steps)
        start_rows = first_is_start.reshape(-1)
        scores: list[torch.Tensor] = []
        for row_done, row_reward, row_start in zip(done_rows, reward_rows, start_rows, strict=True):
            ends = torch.nonzero(row_done).reshape(-1).tolist()
            # cumulative[t] is the sum of rewards of steps [0, t); an episode over [a, b] sums to
            # cumulative[b + 1] - cumulative[a].
            cumulative = torch.cat([row_reward.new_zeros(1), row_reward.cumsum(0)])
            begin = 0 if bool(row_start) else None
            for end in ends:
                if begin is not None:
                    scores.append(cumulative[end + 1] - cumulative[begin])
                begin = end + 1
        if not scores:
            return torch.zeros(0, dtype=torch.float64)
        return torch.stack(scores)

    @staticmethod
    def _first_step_is_episode_start(batch: TensorDictBase, keys: Any) -> torch.Tensor:
        """Per row (all dims but the last), whether step 0 is the first step of an episode."""
        shape = batch.batch_size
        start = torch.zeros(shape[:-1], dtype=torch.bool)
        if _IS_INIT_KEY in keys:
            is_init = _per_step(batch.get(_IS_INIT_KEY), shape, _IS_INIT_KEY).bool()
            start = start | is_init[..., 0]
        if _STEP_COUNT_KEY in keys:
            step_count = _per_step(batch.get(_STEP_COUNT_KEY), shape, _STEP_COUNT_KEY)
            start = start | (step_count[..., 0] == 0)
        return start

    def __call__(self, batch: TensorDictBase | None, step: int | None = None) -> dict[str, float]:
        """Computes (and, with a logger, logs) the score statistics of ``batch``.

        Args:
            batch: collected data. ``None`` (what the Trainer passes with asynchronous collection)
                yields an empty dict.
            step: step written to this hook's own logger. Defaults to the Trainer's
                ``collected_frames`` when registered, else to the frames this hook has seen.

        Returns:
            ``{f"{prefix}/max": ..., "/min", "/mean", "/std", "/count"}`` as floats, or ``{}`` when
            no episode completed in the batch.
        """
        if batch is None:
            return {}
        scores = self.episode_scores(batch)
        if _MASK_KEY in batch.keys(include_nested=True):
            self.frames_seen += int(batch.get(_MASK_KEY).sum())
        else:
            self.frames_seen += batch.numel()
        if scores.numel() == 0:
            return {}
        result = {
            f"{self.prefix}/max": float(scores.max()),
            f"{self.prefix}/min": float(scores.min()),
            f"{self.prefix}/mean": float(scores.mean()),
            f"{self.prefix}/std": float(scores.std(correction=0)),
            f"{self.prefix}/count": float(scores.numel()),
        }
        if step is None:
            step = self._trainer.collected_frames if self._trainer is not None else self.frames_seen
        _log_to(self.logger, result, step)
        return result

    def state_dict(self) -> dict[str, Any]:
        """Returns the frame counter, so a resumed run keeps its own-logger steps increasing."""
        return {"frames_seen": self.frames_seen}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores the frame counter saved by :meth:`state_dict`."""
        if "frames_seen" not in state_dict:
            raise ValueError(
                f"ScoreHook state needs the key 'frames_seen'; got keys {sorted(state_dict)}."
            )
        self.frames_seen = int(state_dict["frames_seen"])

    def register(self, trainer: Trainer, name: str = "score_hook") -> None:
        """Logs the scores of every collected batch, before the optimisation steps on it.

        Args:
            trainer: the torchrl Trainer.
            name: module name under which the hook is checkpointed.
        """
        _check_not_trainer_logger(self, trainer)
        self._trainer = trainer
        trainer.register_op("pre_steps_log", self)
        trainer.register_module(name, self)


class DiscriminatorAccuracyHook(TrainerHookBase):
    """Logs a GAIL loss's discriminator diagnostics under ``disc/...``.

    From the loss output (a TensorDict or mapping of scalars), every key starting with ``disc_``
    is logged as ``disc/<rest>`` (``disc_acc_policy`` -> ``disc/acc_policy``) and the
    discriminator's loss terms ``loss_discriminator`` and ``loss_gp`` as
    ``disc/loss_discriminator`` and ``disc/loss_gp``. Absent keys (a data source with weight 0)
    are simply not logged; other keys (the policy's own losses) are ignored.

    Where it attaches: torchrl 0.15's ``"post_loss"`` stage receives the sampled sub-batch, not
    the losses, and ``"process_loss"`` is deprecated, so :meth:`register` uses the
    ``"post_optim_complete_log"`` stage, which receives the loss TensorDict averaged over the
    optimisation steps on one collected batch. Hence, inside a Trainer, one row per collected
    batch holds the mean of each diagnostic over that batch's optimisation steps. If the Trainer's
    loss module is not the GAIL loss (the discriminator is trained elsewhere), call the hook on
    the GAIL loss output yourself: ``hook(loss_td, step=...)``.

    Args:
        prefix: namespace of the logged names.
        logger: optional torchrl logger the hook writes to itself on every call (for use without a
            Trainer). With a Trainer leave it ``None``: the Trainer logs what the hook returns.

    Examples:
        >>> import torch
        >>> hook = DiscriminatorAccuracyHook()
        >>> hook({"disc_acc": torch.tensor(0.75), "loss_discriminator": torch.tensor(0.5)})
        {'disc/acc': 0.75, 'disc/loss_discriminator': 0.5}
    """

    def __init__(self, *, prefix: str = "disc", logger: Logger | None = None) -> None:
        if not isinstance(prefix, str) or not prefix.strip("/"):
            raise ValueError(f"prefix must be a non-empty metric namespace, got {prefix!r}.")
        self.prefix = prefix.strip("/")
        self.logger = logger
        self.calls = 0
        self._trainer: Trainer | None = None

    def __call__(
        self,
        loss_td: TensorDictBase | Mapping[str, torch.Tensor | float] | None,
        step: int | None = None,
    ) -> dict[str, float]:
        """Extracts (and, with a logger, logs) the discriminator diagnostics of a loss output.

        Args:
            loss_td: output of the GAIL loss. ``None`` yields an empty dict.
            step: step written to this hook's own logger. Defaults to the Trainer's
                ``collected_frames`` when registered, else to the number of calls so far.

        Returns:
            ``{"disc/<name>": value}`` for every discriminator key present, as floats; ``{}``
            when there is none.
        """
        if loss_td is None:
            return {}
        if not isinstance(loss_td, TensorDictBase | Mapping):
            raise ValueError(
                "DiscriminatorAccuracyHook expects the loss output as a TensorDict or a mapping "
                f"of scalars, got {type(loss_td).__name__}."
            )
        self.calls += 1
        result: dict[str, float] = {}
        # Iterating a TensorDict walks its batch dimension, not its keys.
        names = list(loss_td.keys())
        for key in names:
            if not isinstance(key, str):
                continue
            if key.startswith(_DISC_DIAGNOSTIC_PREFIX):
                name = key[len(_DISC_DIAGNOSTIC_PREFIX) :]
            elif key in _DISC_LOSS_KEYS:
                name = key
            else:
                continue
            result[f"{self.prefix}/{name}"] = self._scalar(key, loss_td[key])
        if not result:
            return {}
        if step is None:
            step = self._trainer.collected_frames if self._trainer is not None else self.calls
        _log_to(self.logger, result, step)
        return result

    @staticmethod
    def _scalar(key: str, value: Any) -> float:
        if isinstance(value, torch.Tensor):
            if value.numel() != 1:
                raise ValueError(
                    f"Discriminator diagnostic {key!r} has shape {tuple(value.shape)}; expected a "
                    "scalar (build the loss with reduction='mean')."
                )
            return float(value.detach())
        if isinstance(value, int | float):
            return float(value)
        raise ValueError(
            f"Discriminator diagnostic {key!r} is a {type(value).__name__}; expected a scalar "
            "tensor or a number."
        )

    def _on_optim_complete(
        self, optim_steps: int, average_losses: TensorDictBase | None
    ) -> dict[str, float]:
        # Signature of the Trainer's "post_optim_complete_log" stage.
        return self(average_losses)

    def state_dict(self) -> dict[str, Any]:
        """Returns the call counter, so a resumed run keeps its own-logger steps increasing."""
        return {"calls": self.calls}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores the call counter saved by :meth:`state_dict`."""
        if "calls" not in state_dict:
            raise ValueError(
                "DiscriminatorAccuracyHook state needs the key 'calls'; got keys "
                f"{sorted(state_dict)}."
            )
        self.calls = int(state_dict["calls"])

    def register(self, trainer: Trainer, name: str = "disc_accuracy_hook") -> None:
        """Logs the discriminator diagnostics once per collected batch, after its optimisation.

        Args:
            trainer: the torchrl Trainer whose loss module outputs the GAIL diagnostics.
            name: module name under which the hook is checkpointed.
        """
        _check_not_trainer_logger(self, trainer)
        self._trainer = trainer
        trainer.register_op("post_optim_complete_log", self._on_optim_complete)
        trainer.register_module(name, self)
