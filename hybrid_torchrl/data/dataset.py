"""``ExpertDataset``: a read-only, memory-mapped view of recorded expert episodes."""

from __future__ import annotations

import copy
import math
import os
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import MemoryMappedTensor, TensorDict, TensorDictBase
from torchrl.data import RandomSampler, TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers import ImmutableDatasetWriter, Sampler
from torchrl.envs import Compose, Transform

from hybrid_torchrl.data.frames import FrameStackTransform, rebuild_frames
from hybrid_torchrl.data.index import EpisodeIndex, required_sizes, verify_files
from hybrid_torchrl.data.legacy import (
    check_legacy_files,
    open_legacy,
    read_legacy_meta,
    verify_legacy_checksums,
)
from hybrid_torchrl.data.meta import (
    FRAMES,
    LEGACY_SCHEMA_VERSION,
    OFFSETS,
    OFFSETS_KEY,
    dtype_from_name,
    key_name,
    load_meta_json,
    read_meta,
    stored_leaves,
)
from hybrid_torchrl.data.sampler import IndexSampler, IndexSamplerWithoutReplacement
from hybrid_torchrl.data.writer import DatasetWriter, check_sizes

Frames = dict[tuple[str, ...], tuple[torch.Tensor, int]]


class ExpertDataset:
    """Recorded episodes of one source (human, human proxy or RL expert) in one environment.

    The data stays on disk: the dataset's files are mapped copy-on-write, so pages are read when
    used and in-place changes never reach the files. See :mod:`hybrid_torchrl.data.meta` for the
    format.

    Read rows with ``dataset[index]``, :meth:`episode` and :meth:`replay_buffer`: they rebuild
    frame-stacked observations (stored one frame at a time) for the rows read only. :attr:`td`
    holds every transition at once; for a dataset without frame-stacked keys it is the memory
    maps themselves, with them it builds every stack in RAM on first use.

    Make one with :meth:`open`; write one with :meth:`writer`.

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> def episode(steps):  # what a torchrl collector records, here 3-number states
        ...     last = torch.arange(steps).eq(steps - 1).unsqueeze(-1)
        ...     return TensorDict({
        ...         "observation": torch.randn(steps, 3), "action": torch.randint(4, (steps,)),
        ...         "next": {"observation": torch.randn(steps, 3), "reward": torch.ones(steps, 1),
        ...                  "done": last, "terminated": last, "truncated": last & False},
        ...     }, batch_size=[steps])
        >>> folder = tempfile.TemporaryDirectory()
        >>> with ExpertDataset.writer(folder.name, source="human_proxy", env_id="Toy-v0") as w:
        ...     w.add_episodes([episode(30), episode(20)])
        [0, 1]
        >>> dataset = ExpertDataset.open(folder.name)
        >>> dataset.episodes, dataset.episode_returns
        ([(0, 30), (30, 50)], [30.0, 20.0])
        >>> train, test = dataset.split(test_size=10, seed=0)
        >>> len(train), len(test)
        (40, 10)
        >>> train.replay_buffer(batch_size=8).sample()["observation"].shape
        torch.Size([8, 3])
        >>> folder.cleanup()
    """

    def __init__(
        self,
        path: Path,
        meta: dict[str, Any],
        storage: TensorDictBase,
        *,
        frames: Frames | None = None,
        index: EpisodeIndex | None = None,
        num_episodes: int,
        records: np.ndarray | None = None,
    ) -> None:
        # Use ExpertDataset.open: it checks the files before mapping them.
        self._path = path
        self._meta = meta
        self._storage = storage
        self._frames: Frames = dict(frames or {})
        self._index = index
        self._num_episodes = num_episodes
        self._records = records
        self._td: TensorDictBase | None = None if self._frames else storage

    # -- making ----------------------------------------------------------------------------------

    @classmethod
    def open(cls, path: str | os.PathLike[str], *, verify: bool = True) -> ExpertDataset:
        """Opens a dataset read-only after checking its files.

        Without ``verify`` the cost does not depend on the number of episodes: ``meta.json``, the
        last record of the episode index and the size of every file are checked before anything
        is mapped (a memory map of a short file would silently extend it with zeros). With
        ``verify`` (the default) every index record and every byte is hashed and compared with
        the recorded checksums (BLAKE3, or BLAKE2b in datasets written before BLAKE3: the
        algorithm ``meta.json`` names), reading the whole dataset once: for a large dataset opened
        often, pass ``verify=False`` and run ``hybrid-torchrl dataset validate PATH`` (or
        :meth:`validate`) once instead. No file is ever written or modified.

        Bytes past the committed length of a file (an episode whose commit was cut short by a
        kill) are ignored. A schema 1 dataset opens too, read-only (``dataset upgrade`` converts
        it).

        Args:
            path: the dataset folder.
            verify: check checksums as well as sizes.

        Raises:
            DatasetNotFoundError: the folder, its ``meta.json``, its index or a data file is
                missing (also a :class:`FileNotFoundError`).
            DatasetError: not a dataset, a newer schema, a damaged index record, a truncated file
                or a checksum mismatch (also a :class:`ValueError`). The message names the path
                and the fault.
        """
        path = Path(path)
        if load_meta_json(path)["schema_version"] == LEGACY_SCHEMA_VERSION:
            meta, td = open_legacy(path, verify=verify)
            return cls(path, meta, td, num_episodes=meta["num_episodes"])
        meta = read_meta(path)
        index = EpisodeIndex(path, meta)
        count = index.committed()
        last = index.last(count)
        files = meta["files"]
        sizes = required_sizes(files, last)
        check_sizes(path, files, sizes)
        records = None
        if verify:
            records = index.read_all(count, check=True)
            verify_files(path, index, records)
        transitions = 0 if last is None else int(last["end"])
        leaves: dict[str, Any] = {}
        frames: Frames = {}
        slot = 0
        for entry in files:
            dtype = dtype_from_name(entry["dtype"])
            key = tuple(entry["key"])
            if entry["kind"] == FRAMES:
                count_frames = int(last["frames_end"][slot]) if last is not None else 0
                slot += 1
                tensor = _map(path / entry["file"], dtype, (count_frames, *entry["shape"]))
                # A plain tensor over the same pages: indexing a MemoryMappedTensor subclass
                # costs more than the copy it makes.
                frames[key] = (tensor.as_subclass(torch.Tensor), entry["stack"])
                continue
            if entry["kind"] == OFFSETS:
                key = (OFFSETS_KEY, *key)
            tensor = _map(path / entry["file"], dtype, (transitions, *entry["shape"]))
            node = leaves
            *parents, name = key
            for parent in parents:
                node = node.setdefault(parent, {})
            node[name] = tensor
        storage = TensorDict(leaves, batch_size=[transitions])
        storage.lock_()
        return cls(
            path, meta, storage, frames=frames, index=index, num_episodes=count, records=records
        )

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
        frame_keys: Sequence[str | tuple[str, ...]] | None = None,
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
            frame_keys=frame_keys,
            **({} if required_keys is None else {"required_keys": required_keys}),
        )

    def validate(self) -> None:
        """Re-hashes every file and compares it with the recorded checksums.

        Raises:
            DatasetError: naming the file and episode that changed.
        """
        if self.schema_version == LEGACY_SCHEMA_VERSION:
            meta = read_legacy_meta(self._path)
            check_legacy_files(self._path, meta)
            verify_legacy_checksums(self._path, meta)
            return
        assert self._index is not None
        count = self._index.committed()
        check_sizes(
            self._path,
            self._meta["files"],
            required_sizes(self._meta["files"], self._index.last(count)),
        )
        records = self._index.read_all(self._num_episodes, check=True)
        verify_files(self._path, self._index, records)

    # -- what is in it ---------------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The dataset folder."""
        return self._path

    @property
    def td(self) -> TensorDictBase:
        """All transitions: a locked TensorDict of batch size ``[len(self)]``.

        Without frame-stacked keys its leaves are the memory maps themselves (nothing is read
        until used). With them, the first access rebuilds every stack in RAM (``K`` times the
        frames' size, twice): prefer ``dataset[index]``, :meth:`episode` or :meth:`replay_buffer`
        for large frame datasets.
        """
        if self._td is None:
            td = rebuild_frames(self._storage, self._frames)
            td.lock_()
            self._td = td
        return self._td

    @property
    def storage_td(self) -> TensorDictBase:
        """The stored rows: :attr:`td` with each frame-stacked pair replaced by its frame offsets
        under ``"_frame_offsets"`` (memory maps, never copied)."""
        return self._storage

    @property
    def frames(self) -> Frames:
        """Each frame-stacked key's memory-mapped frames ``[F, *frame]`` and stack length."""
        return dict(self._frames)

    @property
    def metadata(self) -> dict[str, Any]:
        """A copy of ``meta.json`` (schema, env, source, specs, files), with ``num_episodes`` and
        ``num_transitions``."""
        meta = copy.deepcopy(self._meta)
        meta["num_episodes"] = self.num_episodes
        meta["num_transitions"] = len(self)
        return meta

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
        """``"human"``, ``"human_proxy"``, ``"rl_expert"`` or ``"agent"``."""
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
        return self._num_episodes

    def _episode_records(self) -> tuple[np.ndarray, np.ndarray]:
        """Each episode's end and return, read from the index on first use."""
        if self.schema_version == LEGACY_SCHEMA_VERSION:
            episodes = self._meta["episodes"]
            return (
                np.array([e["end"] for e in episodes], dtype=np.int64),
                np.array([e["return"] for e in episodes], dtype=np.float64),
            )
        if self._records is None:
            assert self._index is not None
            self._records = self._index.read_all(self._num_episodes, check=False)
        return self._records["end"].astype(np.int64), self._records["return"]

    @property
    def episodes(self) -> list[tuple[int, int]]:
        """Each episode's ``(start, end)`` transition indices, ``end`` exclusive."""
        ends = self._episode_records()[0].tolist()
        return list(zip([0, *ends[:-1]], ends, strict=True))

    @property
    def episode_returns(self) -> list[float]:
        """Each episode's undiscounted return (sum of ``("next", "reward")``)."""
        return [float(value) for value in self._episode_records()[1]]

    @property
    def episode_lengths(self) -> list[int]:
        """Each episode's number of transitions."""
        ends = self._episode_records()[0]
        return np.diff(ends, prepend=0).tolist()

    @property
    def specs(self) -> dict[str, tuple[torch.dtype, tuple[int, ...]]]:
        """Every stored leaf by display name (``"next.reward"``): dtype and per-step shape."""
        leaves = (
            self._meta["leaves"]
            if self.schema_version == LEGACY_SCHEMA_VERSION
            else stored_leaves(self._meta["files"])
        )
        return {
            key_name(leaf["key"]): (dtype_from_name(leaf["dtype"]), tuple(leaf["shape"]))
            for leaf in leaves
        }

    @property
    def nbytes(self) -> int:
        """Bytes of data the dataset's committed episodes take in its files."""
        total = sum(leaf.numel() * leaf.element_size() for leaf in self._storage.values(True, True))
        return total + sum(data.numel() * data.element_size() for data, _ in self._frames.values())

    def __len__(self) -> int:
        return self._storage.batch_size[0]

    def __getitem__(self, index: Any) -> TensorDictBase:
        """Returns rows ``index`` (an int, slice or index tensor), frame stacks rebuilt."""
        if not self._frames:
            return self._storage[index]
        return rebuild_frames(self._storage[index], self._frames)

    def episode(self, index: int) -> TensorDictBase:
        """Returns episode ``index``: memory-mapped slices (no copy) of the stored rows, and
        rebuilt stacks for frame-stacked keys."""
        count = self.num_episodes
        if not isinstance(index, int) or not -count <= index < count:
            raise IndexError(f"episode index {index!r} out of range for {count} episodes")
        start, end = self.episodes[index]
        return self[start:end]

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

        The storage is a :class:`~torchrl.data.TensorStorage` over the memory-mapped rows
        (:attr:`storage_td`): nothing is copied into RAM but the sampled rows. Frame-stacked keys
        are rebuilt for the sampled rows by a :class:`~hybrid_torchrl.data.FrameStackTransform`
        that runs before ``transform``, so a batch equals the same rows of :attr:`td`. Its writer is torchrl's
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
        if self._frames:
            # Frames are gathered for the sampled rows only, before the caller's transform.
            frames_transform = Compose(FrameStackTransform(self._frames))
        buffer = TensorDictReplayBuffer(
            storage=TensorStorage(self._storage),
            sampler=sampler,
            writer=ImmutableDatasetWriter(),
            batch_size=batch_size,
            prefetch=prefetch,
            transform=frames_transform if self._frames else transform,
            generator=generator,
        )
        if self._frames and transform is not None:
            buffer.append_transform(transform)
        return buffer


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
        return self.dataset[self.indices[index]]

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


def _map(file: Path, dtype: torch.dtype, shape: tuple[int, ...]) -> MemoryMappedTensor:
    """Maps ``file`` copy-on-write (its size already checked); an empty shape maps nothing."""
    if math.prod(shape) == 0:
        return MemoryMappedTensor.from_tensor(torch.empty(shape, dtype=dtype))
    return MemoryMappedTensor.from_filename(file, dtype=dtype, shape=shape, mode="r")
