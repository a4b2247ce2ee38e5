"""``ExpertDataset``: a read-only, memory-mapped view of recorded expert episodes."""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers import ImmutableDatasetWriter, Sampler
from torchrl.envs import Transform

from hybrid_torchrl.data.meta import (
    check_files,
    dtype_from_name,
    key_name,
    read_meta,
    verify_checksums,
)
from hybrid_torchrl.data.sampler import IndexSampler, IndexSamplerWithoutReplacement
from hybrid_torchrl.data.writer import DatasetWriter


class ExpertDataset:
    """Recorded episodes of one source (human, human proxy or RL expert) in one environment.

    The data stays on disk: :attr:`td` is a locked TensorDict (batch dimension = transitions)
    whose leaves are copy-on-write memory maps of the dataset's files, so pages are read when used
    and in-place changes never reach the files. See :mod:`hybrid_torchrl.data.meta` for the
    format.

    Make one with :meth:`open`; write one with :meth:`writer`.

    Examples:
        >>> dataset = ExpertDataset.open("runs/gopher_human")  # doctest: +SKIP
        >>> train, test = dataset.split(test_size=1_500, seed=0)  # doctest: +SKIP
        >>> batch = train.replay_buffer(batch_size=32).sample()  # doctest: +SKIP
    """

    def __init__(self, path: Path, meta: dict[str, Any], td: TensorDictBase) -> None:
        # Use ExpertDataset.open: it checks the files before mapping them.
        self._path = path
        self._meta = meta
        self._td = td

    # -- making ----------------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, verify: bool = True) -> ExpertDataset:
        """Opens a dataset read-only after checking its files against ``meta.json``.

        Sizes are always checked before anything is mapped (a memory map of a short file would
        silently extend it with zeros). With ``verify`` every byte is hashed and compared with the
        recorded checksums, which reads the whole dataset once: for a large dataset opened often,
        pass ``verify=False`` and run ``hybrid-torchrl dataset validate PATH`` (or
        :meth:`validate`) once instead. No file is ever written or modified.

        Bytes past the recorded length of a file (an episode whose commit was cut short by a kill)
        are ignored.

        Args:
            path: the dataset folder.
            verify: check checksums as well as sizes.

        Raises:
            DatasetNotFoundError: the folder, its ``meta.json`` or a leaf file is missing (also a
                :class:`FileNotFoundError`).
            DatasetError: not a dataset, a newer schema, a truncated file or a checksum mismatch
                (also a :class:`ValueError`). The message names the path and the fault.
        """
        path = Path(path)
        meta = read_meta(path)
        check_files(path, meta, verify=verify)
        count = meta["num_transitions"]
        leaves: dict[str, Any] = {}
        for leaf in meta["leaves"]:
            tensor = MemoryMappedTensor.from_filename(
                path / leaf["file"],
                dtype=dtype_from_name(leaf["dtype"]),
                shape=(count, *leaf["shape"]),
                mode="r",
            )
            node = leaves
            *parents, name = leaf["key"]
            for parent in parents:
                node = node.setdefault(parent, {})
            node[name] = tensor
        td = TensorDict(leaves, batch_size=[count])
        td.lock_()
        return cls(path, meta, td)

    @staticmethod
    def writer(
        path: str | os.PathLike[str],
        *,
        source: str,
        env_id: str,
        env_version: str | None = None,
        policy_id: str | None = None,
        metadata: Mapping[str, Any] | None = None,
        verify: bool = True,
        required_keys: Sequence[tuple[str, ...]] | None = None,
    ) -> DatasetWriter:
        """Returns a :class:`DatasetWriter` (a context manager with ``add_episode(td)``).

        A new folder becomes a dataset; an existing dataset is appended to (same source, env and
        keys). See :class:`DatasetWriter` for the arguments and the crash guarantees.
        """
        return DatasetWriter(
            path,
            source=source,
            env_id=env_id,
            env_version=env_version,
            policy_id=policy_id,
            metadata=metadata,
            verify=verify,
            **({} if required_keys is None else {"required_keys": required_keys}),
        )

    def validate(self) -> None:
        """Re-hashes every file and compares it with the checksums in ``meta.json``.

        Raises:
            DatasetError: naming the file and episode that changed.
        """
        check_files(self._path, self._meta, verify=False)
        verify_checksums(self._path, self._meta)

    # -- what is in it ---------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The dataset folder."""
        return self._path

    @property
    def td(self) -> TensorDictBase:
        """All transitions: a locked TensorDict of batch size ``[len(self)]`` over memory maps."""
        return self._td

    @property
    def metadata(self) -> dict[str, Any]:
        """A copy of ``meta.json``: schema, env, source, specs, leaves, episodes, checksums."""
        return copy.deepcopy(self._meta)

    @property
    def user_metadata(self) -> dict[str, Any]:
        """A copy of the ``metadata`` given to the writer."""
        return copy.deepcopy(self._meta["user_metadata"])

    @property
    def schema_version(self) -> int:
        """The ``meta.json`` schema of this dataset (at most :data:`SCHEMA_VERSION`)."""
        return self._meta["schema_version"]

    @property
    def source(self) -> str:
        """``"human"``, ``"human_proxy"`` or ``"rl_expert"``."""
        return self._meta["source"]

    @property
    def env_id(self) -> str:
        """The environment's id."""
        return self._meta["env_id"]

    @property
    def env_version(self) -> str | None:
        """The environment's version, if known."""
        return self._meta["env_version"]

    @property
    def policy_id(self) -> str | None:
        """Who or what acted, if recorded."""
        return self._meta["policy_id"]

    @property
    def num_episodes(self) -> int:
        """Episodes in the dataset."""
        return self._meta["num_episodes"]

    @property
    def episodes(self) -> list[tuple[int, int]]:
        """Each episode's ``(start, end)`` transition indices, ``end`` exclusive."""
        return [(episode["start"], episode["end"]) for episode in self._meta["episodes"]]

    @property
    def episode_returns(self) -> list[float]:
        """Each episode's undiscounted return (sum of ``("next", "reward")``)."""
        return [float(episode["return"]) for episode in self._meta["episodes"]]

    @property
    def episode_lengths(self) -> list[int]:
        """Each episode's number of transitions."""
        return [end - start for start, end in self.episodes]

    @property
    def specs(self) -> dict[str, tuple[torch.dtype, tuple[int, ...]]]:
        """Every stored leaf by display name (``"next.reward"``): dtype and per-step shape."""
        return {
            key_name(leaf["key"]): (dtype_from_name(leaf["dtype"]), tuple(leaf["shape"]))
            for leaf in self._meta["leaves"]
        }

    def __len__(self) -> int:
        return self._meta["num_transitions"]

    def __getitem__(self, index: Any) -> TensorDictBase:
        return self._td[index]

    def episode(self, index: int) -> TensorDictBase:
        """Returns episode ``index`` as a memory-mapped slice of :attr:`td` (no copy)."""
        count = self.num_episodes
        if not isinstance(index, int) or not -count <= index < count:
            raise IndexError(f"episode index {index!r} out of range for {count} episodes")
        start, end = self.episodes[index]
        return self._td[start:end]

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(path={str(self._path)!r}, source={self.source!r}, "
            f"env_id={self.env_id!r}, episodes={self.num_episodes}, transitions={len(self)})"
        )

    # -- using it --------------------------------------------------------------------------------

    def split(
        self,
        test_size: int | float,
        *,
        train_size: int | float | None = None,
        seed: int = 0,
    ) -> tuple[DatasetView, DatasetView]:
        """Splits the transitions at random into a training and a test part.

        The paper samples 14,500 training and 1,500 test transitions from 16,000 per expert:
        ``dataset.split(test_size=1_500)``. The parts are disjoint, sorted, the same for the same
        ``seed`` and, without ``train_size``, cover the dataset.

        Args:
            test_size: test transitions, as a count (``int >= 1``) or a fraction in ``(0, 1)``
                (rounded up, as scikit-learn does).
            train_size: training transitions, count or fraction; defaults to all the others.
            seed: seeds the permutation.

        Returns:
            ``(train, test)`` views of this dataset.

        Raises:
            ValueError: if a size is not a positive count or a fraction in ``(0, 1)``, or the two
                do not fit in the dataset with at least one training transition.
        """
        total = len(self)
        test_count = _part_size(test_size, total, "test_size")
        train_count = (
            total - test_count
            if train_size is None
            else _part_size(train_size, total, "train_size")
        )
        if train_count < 1 or train_count + test_count > total:
            raise ValueError(
                f"test_size={test_size!r} and train_size={train_size!r} do not fit in a dataset of "
                f"{total} transitions with at least one training transition"
            )
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise ValueError(f"seed must be an int, got {seed!r}")
        generator = torch.Generator().manual_seed(seed)
        order = torch.randperm(total, generator=generator)
        test = order[:test_count].sort().values
        train = order[test_count : test_count + train_count].sort().values
        return DatasetView(self, train, name="train"), DatasetView(self, test, name="test")

    def replay_buffer(
        self,
        batch_size: int,
        *,
        sampler: Sampler | None = None,
        indices: torch.Tensor | Sequence[int] | None = None,
        replacement: bool = True,
        drop_last: bool = False,
        prefetch: int | None = None,
        transform: Transform | Callable[[TensorDictBase], TensorDictBase] | None = None,
        generator: torch.Generator | None = None,
    ) -> TensorDictReplayBuffer:
        """Returns a torchrl replay buffer that samples from the memory-mapped transitions.

        The storage is a :class:`~torchrl.data.TensorStorage` over :attr:`td` itself: nothing is
        copied into RAM but the sampled rows. Its writer is torchrl's
        :class:`~torchrl.data.replay_buffers.ImmutableDatasetWriter`, so the buffer cannot be
        written to. Each sample carries an ``"index"`` entry: its rows in the dataset.

        Args:
            batch_size: transitions per :meth:`sample`.
            sampler: any torchrl sampler over the whole dataset (e.g.
                :class:`~torchrl.data.SliceSampler` with ``end_key=("next", "done")`` for
                sub-trajectories); defaults to :class:`~torchrl.data.RandomSampler`.
            indices: restrict sampling to these rows with an :class:`IndexSampler` (or, without
                replacement, :class:`IndexSamplerWithoutReplacement`); not with ``sampler``.
            replacement: with ``indices``, sample with replacement or by epochs.
            drop_last: with ``indices`` and no replacement, skip a final short batch.
            prefetch: batches to prefetch in background threads.
            transform: applied to every sampled batch.
            generator: the random generator of the buffer (for reproducible sampling).

        Raises:
            ValueError: for an empty dataset, a bad ``batch_size``, or both ``sampler`` and
                ``indices``.
        """
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}")
        if len(self) == 0:
            raise ValueError(f"dataset {str(self._path)!r} holds no transitions to sample")
        if indices is not None:
            if sampler is not None:
                raise ValueError(
                    "pass either sampler or indices: indices already choose an IndexSampler"
                )
            if replacement:
                sampler = IndexSampler(indices)
            else:
                sampler = IndexSamplerWithoutReplacement(indices, drop_last=drop_last)
            if sampler.max_index >= len(self):
                raise ValueError(
                    f"index {sampler.max_index} is out of range for a dataset of {len(self)} "
                    "transitions"
                )
        elif sampler is None:
            sampler = RandomSampler()
        return TensorDictReplayBuffer(
            storage=TensorStorage(self._td),
            sampler=sampler,
            writer=ImmutableDatasetWriter(),
            batch_size=batch_size,
            prefetch=prefetch,
            transform=transform,
            generator=generator,
        )


class DatasetView:
    """Some transitions of an :class:`ExpertDataset`, by index (e.g. one part of a split).

    Nothing is copied: rows are read from the dataset's memory maps when indexed or sampled.

    Args:
        dataset: the dataset viewed.
        indices: its rows in this view (1-D integer tensor).
        name: a label for ``repr`` (``"train"``, ``"test"``).
    """

    def __init__(
        self, dataset: ExpertDataset, indices: torch.Tensor, *, name: str = "view"
    ) -> None:
        indices = torch.as_tensor(indices, dtype=torch.long)
        if indices.ndim != 1:
            raise ValueError(f"indices must be 1-D, got shape {list(indices.shape)}")
        if indices.numel() and not (int(indices.min()) >= 0 and int(indices.max()) < len(dataset)):
            raise ValueError(f"indices must lie in [0, {len(dataset)}) for {dataset!r}")
        self.dataset = dataset
        self.indices = indices
        self.name = name

    @property
    def source(self) -> str:
        """The source of the viewed dataset."""
        return self.dataset.source

    def __len__(self) -> int:
        return self.indices.numel()

    def __getitem__(self, index: Any) -> TensorDictBase:
        """Returns view rows ``index`` (a copy of just those rows)."""
        return self.dataset.td[self.indices[index]]

    def replay_buffer(
        self,
        batch_size: int,
        *,
        replacement: bool = True,
        drop_last: bool = False,
        prefetch: int | None = None,
        transform: Transform | Callable[[TensorDictBase], TensorDictBase] | None = None,
        generator: torch.Generator | None = None,
    ) -> TensorDictReplayBuffer:
        """Returns a replay buffer over the whole dataset that samples only this view's rows.

        See :meth:`ExpertDataset.replay_buffer`; ``replacement=False`` iterates by epochs.
        """
        if len(self) == 0:
            raise ValueError(f"the {self.name} view of {self.dataset!r} is empty")
        return self.dataset.replay_buffer(
            batch_size,
            indices=self.indices,
            replacement=replacement,
            drop_last=drop_last,
            prefetch=prefetch,
            transform=transform,
            generator=generator,
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, transitions={len(self)}, dataset={self.dataset!r})"


def _part_size(size: int | float, total: int, name: str) -> int:
    """Returns a split part's count from a count or a fraction of ``total``."""
    if isinstance(size, bool) or not isinstance(size, (int, float)):
        raise ValueError(f"{name} must be an int count or a float fraction, got {size!r}")
    if isinstance(size, float):
        if not 0.0 < size < 1.0:
            raise ValueError(f"{name} as a fraction must lie in (0, 1), got {size!r}")
        # Rounded first so that float noise (0.1 * 16000 = 1600.0000000000002) does not add one.
        return math.ceil(round(size * total, 6))
    if size < 1:
        raise ValueError(f"{name} as a count must be >= 1, got {size!r}")
    return size
