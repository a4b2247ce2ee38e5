"""A torchrl sampler that draws only from a fixed subset of a storage's indices."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torchrl.data.replay_buffers import Sampler
from torchrl.data.replay_buffers.storages import Storage


class IndexSampler(Sampler):
    """Samples storage indices from a fixed index set, e.g. the training part of a split.

    torchrl's samplers draw from the whole storage; restricting them to part of a dataset would
    otherwise need a copy of that part. This sampler leaves the storage whole (a memory-mapped
    dataset stays on disk) and returns storage indices from ``indices`` only, so the ``"index"``
    a replay buffer writes into each sample is a row of the full dataset.

    Args:
        indices: the storage indices to draw from (1-D integer tensor or sequence, non-empty).

    Keyword Args:
        replacement: draw uniformly with replacement (``True``, like
            :class:`~torchrl.data.RandomSampler`) or go through a random permutation of
            ``indices`` and start a new one when it runs out (``False``, like
            :class:`~torchrl.data.SamplerWithoutReplacement`; iterating over the replay buffer then
            yields one epoch).
        drop_last: without replacement, skip the final batch when it would be short.
        shuffle: without replacement, permute (``True``) or go in the order of ``indices``.

    Raises:
        ValueError: if ``indices`` is empty, not integer or not 1-D, or holds a negative index.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import TensorDictReplayBuffer, TensorStorage
        >>> data = TensorDict({"x": torch.arange(10)}, batch_size=[10])
        >>> buffer = TensorDictReplayBuffer(
        ...     storage=TensorStorage(data), sampler=IndexSampler([2, 4, 6]), batch_size=5)
        >>> bool(torch.isin(buffer.sample()["x"], torch.tensor([2, 4, 6])).all())
        True
    """

    def __init__(
        self,
        indices: torch.Tensor | list[int] | tuple[int, ...],
        *,
        replacement: bool = True,
        drop_last: bool = False,
        shuffle: bool = True,
    ) -> None:
        indices = torch.as_tensor(indices)
        if indices.ndim != 1 or indices.numel() == 0:
            raise ValueError(
                f"indices must be a non-empty 1-D tensor, got shape {list(indices.shape)}"
            )
        if (
            indices.dtype.is_floating_point
            or indices.dtype.is_complex
            or indices.dtype == torch.bool
        ):
            raise ValueError(f"indices must be integers, got dtype {indices.dtype}")
        if int(indices.min()) < 0:
            raise ValueError(f"indices must be >= 0, got {int(indices.min())}")
        self.indices = indices.to(torch.long)
        self._top = int(self.indices.max())
        self.replacement = bool(replacement)
        self.drop_last = bool(drop_last)
        self.shuffle = bool(shuffle)
        # Only sampling without replacement keeps state (the permutation under way).
        self.requires_shared_state = not self.replacement
        self._order: torch.Tensor | None = None
        self._ran_out = False

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Returns ``batch_size`` storage indices drawn from :attr:`indices` and an empty info dict.

        Raises:
            ValueError: if an index is beyond the storage, or ``drop_last`` leaves no batch.
        """
        stored = len(storage)
        if self._top >= stored:
            raise ValueError(f"index {self._top} is out of range for a storage of {stored} items")
        if self.replacement:
            positions = torch.randint(len(self.indices), (batch_size,), generator=self._rng)
            return self.indices[positions], {}
        if self.drop_last and batch_size > len(self.indices):
            raise ValueError(
                f"batch_size {batch_size} exceeds the {len(self.indices)} indices with drop_last"
            )
        if (
            self._order is None
            or self._order.numel() == 0
            or self.drop_last
            and self._order.numel() < batch_size
        ):
            self._new_epoch()
        positions, self._order = self._order[:batch_size], self._order[batch_size:]
        remaining = self._order.numel()
        self._ran_out = remaining == 0 or (self.drop_last and remaining < batch_size)
        return self.indices[positions], {}

    def _new_epoch(self) -> None:
        count = len(self.indices)
        if self.shuffle:
            self._order = torch.randperm(count, generator=self._rng)
        else:
            self._order = torch.arange(count)

    @property
    def ran_out(self) -> bool:
        """Without replacement: whether the last batch finished the permutation (an epoch)."""
        return self._ran_out

    @ran_out.setter
    def ran_out(self, value: bool) -> None:
        self._ran_out = bool(value)

    def _empty(self) -> None:
        self._order = None
        self._ran_out = False

    def state_dict(self) -> dict[str, Any]:
        """Returns the indices and the rest of the permutation under way."""
        return {
            "indices": self.indices.clone(),
            "order": None if self._order is None else self._order.clone(),
            "ran_out": self._ran_out,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s output."""
        self.indices = torch.as_tensor(state_dict["indices"], dtype=torch.long)
        self._top = int(self.indices.max())
        order = state_dict["order"]
        self._order = None if order is None else torch.as_tensor(order, dtype=torch.long)
        self._ran_out = bool(state_dict["ran_out"])

    def dumps(self, path: str | Path) -> None:
        """Writes the state as JSON to ``path/index_sampler.json``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        state = self.state_dict()
        content = {
            "indices": state["indices"].tolist(),
            "order": None if state["order"] is None else state["order"].tolist(),
            "ran_out": state["ran_out"],
        }
        (path / "index_sampler.json").write_text(json.dumps(content), encoding="utf-8")

    def loads(self, path: str | Path) -> None:
        """Reads a state written by :meth:`dumps`."""
        content = json.loads((Path(path) / "index_sampler.json").read_text(encoding="utf-8"))
        self.load_state_dict(content)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_indices={len(self.indices)}, "
            f"replacement={self.replacement}, drop_last={self.drop_last}, shuffle={self.shuffle})"
        )
