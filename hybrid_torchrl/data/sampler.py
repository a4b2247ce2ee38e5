"""torchrl samplers that draw only from a fixed subset of a storage's indices."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torchrl.data.replay_buffers import Sampler
from torchrl.data.replay_buffers.samplers import base as _sampler_base
from torchrl.data.replay_buffers.storages import Storage

_STATE_FILE = "index_sampler.json"


def _check_indices(indices: torch.Tensor | list[int] | tuple[int, ...]) -> torch.Tensor:
    indices = torch.as_tensor(indices)
    if indices.ndim != 1 or indices.numel() == 0:
        raise ValueError(f"indices must be a non-empty 1-D tensor, got shape {list(indices.shape)}")
    if indices.dtype.is_floating_point or indices.dtype.is_complex or indices.dtype == torch.bool:
        raise ValueError(f"indices must be integers, got dtype {indices.dtype}")
    if int(indices.min()) < 0:
        raise ValueError(f"indices must be >= 0, got {int(indices.min())}")
    return indices.to(torch.long)


class IndexSampler(Sampler):
    """Samples storage indices uniformly, with replacement, from a fixed index set.

    torchrl's samplers draw from the whole storage; restricting them to part of a dataset (the
    training part of a split) would otherwise need a copy of that part. This sampler leaves the
    storage whole (a memory-mapped dataset stays on disk) and returns storage indices from
    ``indices`` only, so the ``"index"`` a replay buffer writes into each sample is a row of the
    full storage.

    As with torchrl's :class:`~torchrl.data.RandomSampler`, ``IndexSampler(indices,
    replacement=False)`` makes an :class:`IndexSamplerWithoutReplacement`.

    Args:
        indices: the storage indices to draw from (1-D integer tensor or sequence, non-empty).

    Raises:
        ValueError: if ``indices`` is empty, not integer or not 1-D, or holds a negative index;
            when sampling, if an index is beyond the storage.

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

    # Draws depend only on the indices and the generator.
    requires_shared_state = False

    def __init__(self, indices: torch.Tensor | list[int] | tuple[int, ...]) -> None:
        self._set_indices(indices)

    def _set_indices(self, indices: torch.Tensor | list[int] | tuple[int, ...]) -> None:
        self.indices = _check_indices(indices)
        self.max_index = int(self.indices.max())

    def _check_storage(self, storage: Storage) -> None:
        if self.max_index >= len(storage):
            raise ValueError(
                f"index {self.max_index} is out of range for a storage of {len(storage)} items"
            )

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Returns ``batch_size`` storage indices drawn from :attr:`indices` and an empty info."""
        self._check_storage(storage)
        positions = torch.randint(len(self.indices), (batch_size,), generator=self._rng)
        return self.indices[positions], {}

    def _empty(self) -> None:
        return None

    def state_dict(self) -> dict[str, Any]:
        """Returns the indices."""
        return {"indices": self.indices.clone()}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s output."""
        self._set_indices(state_dict["indices"])

    def dumps(self, path: str | Path) -> None:
        """Writes the state as JSON to ``path/index_sampler.json``."""
        path = Path(path)
        path.mkdir(parents=True, exist_ok=True)
        content = {
            name: value.tolist() if isinstance(value, torch.Tensor) else value
            for name, value in self.state_dict().items()
        }
        (path / _STATE_FILE).write_text(json.dumps(content), encoding="utf-8")

    def loads(self, path: str | Path) -> None:
        """Reads a state written by :meth:`dumps`."""
        self.load_state_dict(json.loads((Path(path) / _STATE_FILE).read_text(encoding="utf-8")))

    def __repr__(self) -> str:
        return f"{type(self).__name__}(num_indices={len(self.indices)})"


class IndexSamplerWithoutReplacement(IndexSampler):
    """Goes through a fixed index set in random order, one epoch after another.

    Like torchrl's :class:`~torchrl.data.SamplerWithoutReplacement` restricted to ``indices``: no
    index comes back before all the others were drawn, :attr:`ran_out` turns true with the batch
    that ends an epoch, so iterating over the replay buffer yields one epoch.

    Args:
        indices: the storage indices to draw from (1-D integer tensor or sequence, non-empty).

    Keyword Args:
        drop_last: skip the final batch of an epoch when it would be short.
        shuffle: permute each epoch (``True``) or go in the order of ``indices``.
    """

    # The permutation under way is state every consumer must see.
    requires_shared_state = True

    def __init__(
        self,
        indices: torch.Tensor | list[int] | tuple[int, ...],
        *,
        drop_last: bool = False,
        shuffle: bool = True,
    ) -> None:
        super().__init__(indices)
        self.drop_last = bool(drop_last)
        self.shuffle = bool(shuffle)
        self._order: torch.Tensor | None = None
        self._ran_out = False

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Returns the next at most ``batch_size`` indices of the epoch and an empty info.

        Raises:
            ValueError: if an index is beyond the storage, or ``drop_last`` leaves no batch.
        """
        self._check_storage(storage)
        if self.drop_last and batch_size > len(self.indices):
            raise ValueError(
                f"batch_size {batch_size} exceeds the {len(self.indices)} indices with drop_last"
            )
        if (
            self._order is None
            or self._order.numel() == 0
            or (self.drop_last and self._order.numel() < batch_size)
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
        """Whether the last batch finished an epoch."""
        return self._ran_out

    @ran_out.setter
    def ran_out(self, value: bool) -> None:
        self._ran_out = bool(value)

    def _empty(self) -> None:
        self._order = None
        self._ran_out = False

    def state_dict(self) -> dict[str, Any]:
        """Returns the indices and the rest of the epoch under way."""
        return {
            "indices": self.indices.clone(),
            "order": None if self._order is None else self._order.clone(),
            "ran_out": self._ran_out,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Restores :meth:`state_dict`'s output."""
        self._set_indices(state_dict["indices"])
        order = state_dict["order"]
        self._order = None if order is None else torch.as_tensor(order, dtype=torch.long)
        self._ran_out = bool(state_dict["ran_out"])

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(num_indices={len(self.indices)}, drop_last={self.drop_last}, "
            f"shuffle={self.shuffle})"
        )


# torchrl dispatches ``Sampler(replacement=False)`` through this table (as for RandomSampler).
_sampler_base._REPLACEMENT_DISPATCH[IndexSampler] = IndexSamplerWithoutReplacement
