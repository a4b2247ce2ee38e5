"""Appending finished episodes to an expert dataset, one durable commit per episode."""

from __future__ import annotations

import contextlib
import copy
import ctypes
import ctypes.util
import fcntl
import math
import os
import re
import sys
import threading
import time
import uuid
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor, wait
from functools import partial
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import tensordict
import torch
import torchrl
from tensordict import TensorDictBase

from hybrid_torchrl.data.frames import encode_stacks, frame_keys, is_shifted, shifted_frames
from hybrid_torchrl.data.index import (
    EpisodeIndex,
    digest,
    record_dtype,
    required_sizes,
    seal,
    verify_files,
)
from hybrid_torchrl.data.meta import (
    CHECKSUM_ALGORITHM,
    DATA_DIR,
    FORMAT_NAME,
    FRAMES,
    INDEX_FILE,
    LOCK_FILE,
    META_FILE,
    OFFSETS,
    OFFSETS_KEY,
    ROWS,
    SCHEMA_VERSION,
    DatasetError,
    DatasetNotFoundError,
    check_json,
    check_key,
    check_source,
    dtype_name,
    file_row_bytes,
    fsync_dir,
    key_name,
    key_tuple,
    leaf_file,
    next_key,
    package_version,
    read_meta,
    spec_entries,
    stored_leaves,
    write_error,
    write_json_atomic,
)

REQUIRED_KEYS: tuple[tuple[str, ...], ...] = (
    ("observation",),
    ("action",),
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)
"""Transition keys every episode must hold: those a torchrl collector produces."""

ROLLOUT_KEYS: tuple[tuple[str, ...], ...] = tuple(
    key for key in REQUIRED_KEYS if key[-1] != "observation"
)
"""What an evaluation rollout must hold: observations may be left out (frames of thousands of
episodes would not fit on disk; scores, actions and a compact state are what evaluation reads)."""

DONE_KEY = ("next", "done")
REWARD_KEY = ("next", "reward")

# An episode of at least this many bytes is hashed in a worker thread, all its chunks in one task
# (both hashes release the GIL), while the fsyncs wait on the disk; a smaller one costs less to
# hash than to hand over.
_PARALLEL_HASH_BYTES = 1 << 16

# The writer's threads at most: each data file's fsync, and the hashes of episodes.
_MAX_THREADS = 32

# Files a crashed writer may leave in a folder before its first meta.json exists.
_WRITER_LEFTOVERS = frozenset({LOCK_FILE, f".{META_FILE}.tmp", INDEX_FILE})


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _env_version(env_id: str) -> str | None:
    # Gym-style ids carry their version: "ALE/Gopher-v5" -> "v5".
    match = re.search(r"-(v\d+)$", env_id)
    return match.group(1) if match else None


def _write_all(fd: int, data: memoryview, offset: int) -> None:
    """Writes all of ``data`` at ``offset``: a write cut short at the file-size limit or a full
    disk returns a short count first, and the next one raises."""
    while len(data):
        written = os.pwrite(fd, data, offset)
        if written == 0:
            raise OSError(28, os.strerror(28))
        data, offset = data[written:], offset + written


def _libc_sync_file_range() -> Callable[[int, int, int, int], int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        function = ctypes.CDLL(
            ctypes.util.find_library("c") or None, use_errno=True
        ).sync_file_range
    except (OSError, AttributeError):
        return None
    function.argtypes = (ctypes.c_int, ctypes.c_int64, ctypes.c_int64, ctypes.c_uint)
    function.restype = ctypes.c_int
    return function


_SYNC_FILE_RANGE = _libc_sync_file_range()
_SYNC_FILE_RANGE_WRITE = 2

# A chunk at least this large is written in pieces of this size, the writeback of each to the
# disk started as soon as it is in the page cache.
_WRITEBACK_PIECE = 1 << 20


def _write_and_start_writeback(fd: int, data: memoryview, offset: int) -> None:
    """Writes all of ``data`` at ``offset`` (:func:`_write_all`) and starts writing it to the disk.

    A chunk of ``_WRITEBACK_PIECE`` bytes or more goes in pieces of that size, and after each
    piece the kernel is asked to start its writeback (``sync_file_range`` with
    ``SYNC_FILE_RANGE_WRITE``, Linux only): the disk works on the start of a large frames chunk
    while the rest of it and the other files are written. That call only starts the writeback
    and returns; it makes nothing durable, the fsync that follows does, and an error of that
    writeback is reported by the fsync (the call's own result is not needed).
    """
    if _SYNC_FILE_RANGE is None or len(data) < _WRITEBACK_PIECE:
        _write_all(fd, data, offset)
        return
    for start in range(0, len(data), _WRITEBACK_PIECE):
        piece = data[start : start + _WRITEBACK_PIECE]
        _write_all(fd, piece, offset + start)
        _SYNC_FILE_RANGE(fd, offset + start, len(piece), _SYNC_FILE_RANGE_WRITE)


def _fsync_started(fd: int, started: threading.Semaphore) -> None:
    """``os.fsync(fd)``, releasing ``started`` as it begins."""
    started.release()
    os.fsync(fd)


def _digests(chunks: Sequence[np.ndarray], algorithm: str) -> np.ndarray:
    """Returns the digests of an episode's chunks, one row of ``uint8`` per data file."""
    joined = b"".join(digest(chunk, algorithm) for chunk in chunks)
    return np.frombuffer(joined, np.uint8).reshape(len(chunks), -1)


class DatasetWriter:
    """Writes finished episodes to a dataset folder; reopening an existing dataset appends to it.

    Every :meth:`add_episode` appends the episode's bytes to the dataset's data files, fsyncs them,
    then appends and fsyncs one record to the episode index (``episodes.idx``): that record is the
    commit. When it returns the episode is on disk; a process killed at any point leaves a dataset
    that opens with every episode committed before the kill. An episode whose commit did not
    happen leaves bytes past the committed lengths; readers ignore them and the next writer cuts
    them off. The cost of a commit does not grow with the number of episodes (see
    :mod:`hybrid_torchrl.data.meta` for the format). :meth:`add_episodes` commits several episodes
    with one round of fsyncs (bulk imports).

    A write that fails because the disk is full or the file-size limit is reached raises
    :class:`~hybrid_torchrl.data.DatasetError` naming the file; the episode is not committed and
    the dataset still opens with every episode before it.

    Frame-stacked observations (a key and its ``("next", ...)`` twin of per-step shape
    ``[K, *frame]``, e.g. Gopher's ``uint8 [4, 84, 84]``) are stored as frames, each once
    (:mod:`hybrid_torchrl.data.frames`); reading them gives back the same tensors.

    Only one writer may have a folder open at a time (an ``flock`` on ``PATH/.lock``, released by
    the kernel if the process dies).

    Use :meth:`hybrid_torchrl.data.ExpertDataset.writer` to make one.

    Args:
        path: the dataset folder; created if missing, appended to if it holds a dataset.
        source: one of :data:`~hybrid_torchrl.data.SOURCES`; scripted stand-ins are ``"human_proxy"``.
        env_id: the environment's id, e.g. ``"ALE/Gopher-v5"``.
        env_version: the environment's version; defaults to the ``-vN`` suffix of ``env_id``.
        policy_id: who or what acted, e.g. a checkpoint name or a player's pseudonym.
        metadata: extra JSON facts stored as ``user_metadata``. On append, new keys are added and
            a value that differs from the stored one is an error.
        verify: on append, check the checksums of the existing episodes first (sizes and the last
            index record are always checked).
        required_keys: keys every episode must hold; :data:`REQUIRED_KEYS` by default,
            :data:`ROLLOUT_KEYS` for evaluation rollouts stored without observations.
        frame_keys: the root keys to store as frames; ``None`` (default) takes every
            frame-stacked pair of the first episode, ``()`` stores every leaf as rows. Only used
            when the first episode fixes the dataset's layout.

    Raises:
        ValueError: bad ``source``/``env_id``/``metadata``, a non-dataset folder that is not empty,
            an existing dataset recorded with another source, env or policy, or a folder another
            writer holds.
        DatasetError: the existing dataset is damaged, of a newer schema, or of schema 1 (upgrade
            it with ``hybrid-torchrl dataset upgrade PATH``).

    Examples:
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from hybrid_torchrl.data import ExpertDataset
        >>> episode = TensorDict({
        ...     "observation": torch.zeros(3, 2), "action": torch.zeros(3, dtype=torch.long),
        ...     "next": {"observation": torch.ones(3, 2), "reward": torch.ones(3, 1),
        ...              "done": torch.tensor([[False], [False], [True]]),
        ...              "terminated": torch.tensor([[False], [False], [True]]),
        ...              "truncated": torch.zeros(3, 1, dtype=torch.bool)}}, batch_size=[3])
        >>> folder = tempfile.mkdtemp()
        >>> with ExpertDataset.writer(folder, source="rl_expert", env_id="Toy-v0") as writer:
        ...     writer.add_episode(episode)
        0
        >>> ExpertDataset.open(folder).episode_returns
        [3.0]
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        source: str,
        env_id: str,
        env_version: str | None = None,
        policy_id: str | None = None,
        metadata: Mapping[str, Any] | None = None,
        verify: bool = True,
        required_keys: Sequence[tuple[str, ...]] = REQUIRED_KEYS,
        frame_keys: Sequence[str | tuple[str, ...]] | None = None,
    ) -> None:
        self.path = Path(path)
        self.required_keys = tuple(tuple(key) for key in required_keys)
        self.frame_keys = None if frame_keys is None else [key_tuple(k) for k in frame_keys]
        check_source(source)
        if not isinstance(env_id, str) or not env_id:
            raise ValueError(f"env_id must be a non-empty string, got {env_id!r}")
        for name, value in (("env_version", env_version), ("policy_id", policy_id)):
            if value is not None and not isinstance(value, str):
                raise ValueError(f"{name} must be a string or None, got {value!r}")
        if metadata is not None and not isinstance(metadata, Mapping):
            raise ValueError(
                f"metadata must be a dict of JSON values, got {type(metadata).__name__}"
            )
        user_metadata = check_json(dict(metadata or {}), "metadata")

        self._fds: list[int] = []
        self._index_fd: int | None = None
        self._lock_fd: int | None = None
        self._pool: ThreadPoolExecutor | None = None
        self._buffers: dict[tuple[str, ...], torch.Tensor] = {}
        appending = self._prepare_folder()
        self._lock()
        try:
            if appending:
                self._meta = self._open_existing(
                    source, env_id, env_version, policy_id, user_metadata, verify
                )
            else:
                self._meta = self._new_meta(source, env_id, env_version, policy_id, user_metadata)
                self._create_dataset()
        except DatasetError:
            self.close()
            raise
        except OSError as error:
            self.close()
            raise write_error(self.path, self.path / META_FILE, error) from error
        except BaseException:
            self.close()
            raise

    # -- public API -------------------------------------------------------------------------------

    @property
    def num_episodes(self) -> int:
        """Episodes committed so far, including those of earlier sessions."""
        return self._count

    @property
    def num_transitions(self) -> int:
        """Transitions committed so far, including those of earlier sessions."""
        return self._transitions

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._lock_fd is None

    def add_episode(self, episode: TensorDictBase) -> int:
        """Appends one finished episode and commits it to disk before returning.

        Args:
            episode: a TensorDict of batch size ``[T]``, ``T >= 1``, holding :data:`REQUIRED_KEYS`
                and any extra tensors (e.g. ``"teacher_action_value"``, ``"pixels"``). Only its
                last step may be done. Keys, dtypes and per-step shapes must equal the first
                episode's.

        Returns:
            The index of the episode in the dataset.

        Raises:
            ValueError: naming what is wrong with ``episode``; nothing is written then.
            DatasetError: the disk is full or the file-size limit was reached (naming the file);
                the episode is not committed.
        """
        return self.add_episodes([episode])[0]

    def add_episodes(self, episodes: Sequence[TensorDictBase]) -> list[int]:
        """Appends several finished episodes and commits them together (one round of fsyncs).

        Every episode is checked before anything is written; after a crash the dataset holds
        either none of them or a leading part of them, each whole.

        Returns:
            The indices of the episodes in the dataset.

        Raises:
            ValueError: naming the episode and what is wrong with it; nothing is written then.
            DatasetError: as :meth:`add_episode`; none of the episodes is committed.
        """
        if self.closed:
            raise ValueError(f"the writer of {str(self.path)!r} is closed")
        checked = []
        for number, episode in enumerate(episodes):
            try:
                checked.append(self._check_episode(episode))
            except ValueError as error:
                if len(episodes) == 1:
                    raise
                raise ValueError(f"episode {number} of {len(episodes)}: {error}") from None
        if not checked:
            return []
        if not self._meta["files"]:
            self._fix_layout(checked[0][0])
        # Frame stacks are first taken to follow the usual pattern (one new frame a step) and
        # written so; the check of that guess runs while the fsyncs wait on the disk, and a
        # wrong guess is rolled back and written again with the exact encoding.
        if not self._commit(checked, guess=True):
            self._commit(checked, guess=False)
        first = self._count
        self._count += len(checked)
        return list(range(first, self._count))

    def _commit(
        self, checked: Sequence[tuple[dict[tuple[str, ...], torch.Tensor], float]], *, guess: bool
    ) -> bool:
        """Writes and commits ``checked``; returns False (nothing committed) if a guessed frame
        encoding turned out wrong.

        Every ``pwrite`` is done before any fsync starts, then the files are fsynced in parallel
        threads (a journaled filesystem commits them together; without a journal their inode
        writes and cache flushes overlap) while this thread checks the frame guess and the
        hashes run. A large write into the page cache beside running fsyncs was measured several
        times slower than the same write before them (ext4 can make a buffered write wait for a
        journal commit in progress), so writes and fsyncs are not interleaved. What overlaps
        the writes instead is the disk's writeback of their first pieces, started as each
        large piece is written (:func:`_write_and_start_writeback`). The last episode's hashes
        start only once the fsyncs are under way, so that their thread does not take a core from
        the writes the disk is waiting for; those of earlier episodes in a batch start as soon
        as each episode is written.

        The commit point is unchanged: the index record is written and fsynced only after every
        data file's fsync returned.
        """
        files = self._meta["files"]
        sizes = list(self._sizes)
        frames_end = list(self._frames_end)
        transitions = self._transitions
        records = np.zeros(len(checked), dtype=self._record_dtype)
        pending: list[tuple[int, Future]] = []  # (episode, its digests)
        checks: list[Callable[[], bool]] = []
        pool = self._executor()
        failed_file: str | None = None
        last: list[np.ndarray] = []
        try:
            for number, (leaves, episode_return) in enumerate(checked):
                length = next(iter(leaves.values())).shape[0]
                # Only the first episode of a commit may take the reused frames buffer: the
                # chunks of the others are still being hashed when the next is encoded.
                chunks = self._chunks(leaves, frames_end, checks if guess else None, number == 0)
                slot = 0
                for position, (entry, chunk) in enumerate(zip(files, chunks, strict=True)):
                    data = memoryview(chunk).cast("B")
                    failed_file = entry["file"]
                    _write_and_start_writeback(self._fds[position], data, sizes[position])
                    sizes[position] += len(data)
                    if entry["kind"] == FRAMES:
                        frames_end[slot] += len(data) // self._row_bytes[position]
                        slot += 1
                if number < len(checked) - 1:
                    self._hash(chunks, number, records, pending)
                else:
                    last = chunks
                transitions += length
                records[number]["end"] = transitions
                if frames_end:
                    records[number]["frames_end"] = frames_end
                records[number]["return"] = episode_return
            # Parallel fsyncs (see the docstring).
            started = threading.Semaphore(0)
            syncs = [
                (entry["file"], pool.submit(_fsync_started, fd, started))
                for entry, fd in zip(files, self._fds, strict=True)
            ]
            # This thread waits, without the GIL, until every fsync has started: the frame check
            # below is a Python loop around C calls, and workers waiting for the GIL behind it
            # were seen to start their fsyncs a millisecond or more late.
            for _ in syncs:
                started.acquire()
            # The last episode's hashes start after the fsyncs: their thread would otherwise
            # take a core from this thread's writes, which the disk waits for.
            self._hash(last, len(checked) - 1, records, pending)
            guessed_right = all(check() for check in checks)
            for name, future in syncs:
                failed_file = name
                future.result()
            for number, future in pending:
                records[number]["digest"] = future.result()
            if not guessed_right:
                self._roll_back()
                return False
            for number in range(len(checked)):
                seal(self._key, self._count + number, records[number])
            failed_file = INDEX_FILE
            assert self._index_fd is not None
            offset = self._count * self._record_dtype.itemsize
            _write_all(self._index_fd, memoryview(records.tobytes()), offset)
            # The commit point: before it the episodes do not exist, after it they are complete.
            os.fsync(self._index_fd)
        except OSError as error:
            for _, future in pending:
                future.cancel()
            # A hash still running reads a chunk, maybe the reused frames buffer that the next
            # episode will fill: let it finish first.
            wait([future for _, future in pending])
            self._roll_back()
            raise write_error(self.path, failed_file or "?", error) from error
        self._transitions = transitions
        self._sizes = sizes
        self._frames_end = frames_end
        return True

    def close(self) -> None:
        """Closes the data files and releases the folder; committed episodes stay."""
        for fd in self._fds:
            os.close(fd)
        self._fds = []
        if self._index_fd is not None:
            os.close(self._index_fd)
            self._index_fd = None
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(path={str(self.path)!r}, source={self._meta['source']!r}, "
            f"episodes={self.num_episodes}, transitions={self.num_transitions})"
        )

    # -- opening ----------------------------------------------------------------------------------

    def _prepare_folder(self) -> bool:
        """Creates the folder if needed; returns whether it already holds a dataset."""
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"dataset path {str(self.path)!r} is a file, expected a folder")
        if (self.path / META_FILE).exists():
            return True
        if self.path.is_dir():
            foreign = sorted(set(os.listdir(self.path)) - _WRITER_LEFTOVERS)
            if foreign:
                raise ValueError(
                    f"{str(self.path)!r} is not empty and not a dataset (it holds {foreign[:3]}"
                    f"{'...' if len(foreign) > 3 else ''}): refusing to write into it"
                )
        self.path.mkdir(parents=True, exist_ok=True)
        return False

    def _lock(self) -> None:
        fd = os.open(self.path / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ValueError(
                f"dataset {str(self.path)!r} is being written by another process"
            ) from None
        self._lock_fd = fd

    def _new_meta(
        self,
        source: str,
        env_id: str,
        env_version: str | None,
        policy_id: str | None,
        user_metadata: dict[str, Any],
    ) -> dict[str, Any]:
        now = _now()
        return {
            "format": FORMAT_NAME,
            "schema_version": SCHEMA_VERSION,
            # Keys the index records' checks: a record copied from another dataset fails them.
            "dataset_id": uuid.uuid4().hex,
            "source": source,
            "env_id": env_id,
            "env_version": env_version if env_version is not None else _env_version(env_id),
            "policy_id": policy_id,
            "created": now,
            "updated": now,
            "software": {
                "hybrid_torchrl": package_version(),
                "torchrl": torchrl.__version__,
                "tensordict": tensordict.__version__,
                "torch": torch.__version__,
            },
            # Data files hold the tensors' bytes as they are in memory.
            "byte_order": sys.byteorder,
            "checksum_algorithm": CHECKSUM_ALGORITHM,
            "index_file": INDEX_FILE,
            "observation_spec": {},
            "action_spec": {},
            "files": [],
            "user_metadata": user_metadata,
        }

    def _create_dataset(self) -> None:
        # The empty index first: a folder with meta.json always has one.
        fd = os.open(self.path / INDEX_FILE, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)
        os.fsync(fd)
        self._index_fd = fd
        fsync_dir(self.path)
        write_json_atomic(self.path / META_FILE, self._meta)
        self._set_layout()
        self._count = self._transitions = 0

    def _open_existing(
        self,
        source: str,
        env_id: str,
        env_version: str | None,
        policy_id: str | None,
        user_metadata: dict[str, Any],
        verify: bool,
    ) -> dict[str, Any]:
        meta = read_meta(self.path)
        where = f"dataset {str(self.path)!r}"
        for name, given, required in (
            ("source", source, True),
            ("env_id", env_id, True),
            ("env_version", env_version, False),
            ("policy_id", policy_id, False),
        ):
            # An optional field left out keeps the recorded value.
            if (required or given is not None) and meta[name] != given:
                raise ValueError(
                    f"{where} holds {name}={meta[name]!r}, cannot append episodes with "
                    f"{name}={given!r}: write them to another dataset"
                )
        merged = dict(meta["user_metadata"])
        for name, value in user_metadata.items():
            if name in merged and merged[name] != value:
                raise ValueError(
                    f"{where} holds metadata {name}={merged[name]!r}, got {value!r}: "
                    "stored metadata is never overwritten"
                )
            merged[name] = value
        index = EpisodeIndex(self.path, meta)
        count = index.committed()
        last = index.last(count)
        sizes = required_sizes(meta["files"], last)
        check_sizes(self.path, meta["files"], sizes)
        if verify:
            verify_files(self.path, index, index.read_all(count, check=True))
        self._meta = meta
        self._set_layout()
        # Everything checked: only now is anything opened for writing.
        self._index_fd = os.open(self.path / INDEX_FILE, os.O_RDWR)
        self._fds = [os.open(self.path / entry["file"], os.O_RDWR) for entry in meta["files"]]
        # Bytes past the committed lengths are an episode (or a record) never committed.
        for fd, size in zip(self._fds, sizes, strict=True):
            os.ftruncate(fd, size)
        self._fsync_all(self._fds)
        os.ftruncate(self._index_fd, count * self._record_dtype.itemsize)
        os.fsync(self._index_fd)
        self._count = count
        self._transitions = 0 if last is None else int(last["end"])
        self._sizes = sizes
        self._frames_end = (
            []
            if last is None or "frames_end" not in last.dtype.names
            else [int(v) for v in last["frames_end"]]
        )
        if merged != meta["user_metadata"]:
            meta["user_metadata"] = merged
            meta["updated"] = _now()
            write_json_atomic(self.path / META_FILE, meta)
        return meta

    def _set_layout(self) -> None:
        files = self._meta["files"]
        self._key = bytes.fromhex(self._meta["dataset_id"])
        # An appended dataset keeps the algorithm its earlier episodes were hashed with.
        self._algorithm = self._meta["checksum_algorithm"]
        frames = [entry for entry in files if entry["kind"] == FRAMES]
        self._record_dtype = record_dtype(len(files), len(frames))
        self._row_bytes = [file_row_bytes(entry) for entry in files]
        self._sizes = [0] * len(files)
        self._frames_end = [0] * len(frames)
        self._stored = {tuple(leaf["key"]): leaf for leaf in stored_leaves(files)}

    # -- episodes ---------------------------------------------------------------------------------

    def _executor(self) -> ThreadPoolExecutor:
        if self._pool is None:
            # Threads start only when every started one is busy: a commit of F files uses about
            # F fsyncs plus a few hashers.
            self._pool = ThreadPoolExecutor(max_workers=_MAX_THREADS)
        return self._pool

    def _fsync_all(self, fds: Sequence[int]) -> None:
        """Fsyncs ``fds`` in parallel: the filesystem's journal commits them together (one by
        one, each fsync waits for a journal commit of its own)."""
        list(self._executor().map(os.fsync, fds))

    def _fix_layout(self, leaves: Mapping[tuple[str, ...], torch.Tensor]) -> None:
        """Creates the (empty) data files for the layout of the first episode, then records the
        layout in ``meta.json``."""
        stacked = set(frame_keys(leaves, self.frame_keys))
        entries: list[dict[str, Any]] = []
        for key, value in leaves.items():
            if key in stacked:
                common = {"key": list(key), "dtype": dtype_name(value.dtype)}
                entries.append(
                    {
                        "kind": FRAMES,
                        "file": leaf_file(key, FRAMES),
                        **common,
                        "shape": list(value.shape[2:]),
                        "stack": value.shape[1],
                    }
                )
                entries.append(
                    {
                        "kind": OFFSETS,
                        "file": leaf_file(key, OFFSETS),
                        "key": list(key),
                        "dtype": "int64",
                        "shape": [2],
                        "of": leaf_file(key, FRAMES),
                    }
                )
            elif key[0] == "next" and key[1:] in stacked:
                continue
            else:
                entries.append(
                    {
                        "kind": ROWS,
                        "file": leaf_file(key),
                        "key": list(key),
                        "dtype": dtype_name(value.dtype),
                        "shape": list(value.shape[1:]),
                    }
                )
        meta = copy.deepcopy(self._meta)
        meta["files"] = entries
        meta["observation_spec"], meta["action_spec"] = spec_entries(stored_leaves(entries))
        meta["updated"] = _now()
        folders = {self.path / DATA_DIR}
        fds = []
        try:
            for entry in entries:
                file = self.path / entry["file"]
                file.parent.mkdir(parents=True, exist_ok=True)
                folders.add(file.parent)
                # A file left by a writer killed before this layout was recorded holds nothing.
                fds.append(os.open(file, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644))
            self._fsync_all(fds)
            list(self._executor().map(fsync_dir, folders))
            write_json_atomic(self.path / META_FILE, meta)
        except OSError as error:
            for fd in fds:
                os.close(fd)
            raise write_error(self.path, self.path / META_FILE, error) from error
        self._fds = fds
        self._meta = meta
        self._set_layout()

    def _chunks(
        self,
        leaves: Mapping[tuple[str, ...], torch.Tensor],
        frames_end: Sequence[int],
        checks: list[Callable[[], bool]] | None,
        reuse: bool = False,
    ) -> list[np.ndarray]:
        """Returns the bytes the episode adds to each data file, in the order of the files.

        With ``checks``, frame stacks get the encoding of the usual pattern
        (:func:`~hybrid_torchrl.data.frames.shifted_frames`) and the check of that guess is
        appended to ``checks``; without, the exact encoding. With ``reuse``, the guessed frames
        go into this writer's buffer of each key (:meth:`_frames_buffer`) instead of new memory:
        the caller must be done with that buffer's earlier chunk.
        """
        encoded: dict[tuple[str, ...], tuple[torch.Tensor, torch.Tensor]] = {}
        slot = 0
        for entry in self._meta["files"]:
            if entry["kind"] == FRAMES:
                key = tuple(entry["key"])
                stacks = leaves[key].detach().to("cpu")
                following = leaves[next_key(key)].detach().to("cpu")
                if checks is None:
                    encoded[key] = encode_stacks(stacks, following, frames_end[slot])
                else:
                    out = self._frames_buffer(key, stacks) if reuse else None
                    encoded[key] = shifted_frames(stacks, following, frames_end[slot], out)
                    checks.append(partial(is_shifted, stacks, following))
                slot += 1
        chunks = []
        for entry in self._meta["files"]:
            key = tuple(entry["key"])
            if entry["kind"] == ROWS:
                chunks.append(_raw(leaves[key]))
            elif entry["kind"] == FRAMES:
                chunks.append(_raw(encoded[key][0]))
            else:
                chunks.append(_raw(encoded[key][1]))
        return chunks

    def _frames_buffer(self, key: tuple[str, ...], stacks: torch.Tensor) -> torch.Tensor:
        """Returns this writer's buffer for the frames of ``key`` in an episode of ``stacks``
        (``[T, K, *frame]``), sized ``[K + T, *frame]``: one buffer, grown as needed.

        New memory for every episode's frames (about 7 MB for 1000 Gopher steps) costs a page
        fault a page on first touch; a reused buffer is already mapped."""
        length, stack = stacks.shape[:2]
        shape = (length + stack, *stacks.shape[2:])
        buffer = self._buffers.get(key)
        if (
            buffer is None
            or buffer.shape[0] < shape[0]
            or buffer.shape[1:] != shape[1:]
            or buffer.dtype != stacks.dtype
        ):
            buffer = torch.empty(shape, dtype=stacks.dtype)
            self._buffers[key] = buffer
        return buffer[: shape[0]]

    def _hash(
        self,
        chunks: Sequence[np.ndarray],
        number: int,
        records: np.ndarray,
        pending: list[tuple[int, Future]],
    ) -> None:
        """Digests episode ``number``'s chunks: into ``records`` here if they are small, else in
        one pool task, whose future (of :func:`_digests`' rows) is appended to ``pending``."""
        algorithm = self._algorithm
        if sum(chunk.nbytes for chunk in chunks) < _PARALLEL_HASH_BYTES:
            records[number]["digest"] = _digests(chunks, algorithm)
        else:
            pending.append((number, self._executor().submit(_digests, chunks, algorithm)))

    def _roll_back(self) -> None:
        """Cuts the uncommitted bytes after a failed commit (best effort: readers ignore them)."""
        for fd, size in zip(self._fds, self._sizes, strict=True):
            with contextlib.suppress(OSError):
                os.ftruncate(fd, size)
        if self._index_fd is not None:
            with contextlib.suppress(OSError):
                os.ftruncate(self._index_fd, self._count * self._record_dtype.itemsize)

    def _check_episode(
        self, episode: TensorDictBase
    ) -> tuple[dict[tuple[str, ...], torch.Tensor], float]:
        """Returns the episode's leaves by key and its return, or raises ValueError."""
        if not isinstance(episode, TensorDictBase):
            raise ValueError(f"an episode must be a TensorDict, got {type(episode).__name__}")
        if episode.batch_dims != 1:
            raise ValueError(
                f"an episode must have batch size [T], got {list(episode.batch_size)}: cut "
                "collector batches into episodes with EpisodeRecorder or split_episodes"
            )
        length = episode.batch_size[0]
        if length == 0:
            raise ValueError("empty episode (0 transitions): nothing to record")
        leaves: dict[tuple[str, ...], torch.Tensor] = {}
        for key, value in episode.items(include_nested=True, leaves_only=True):
            key = check_key(key_tuple(key))
            if key[0] == OFFSETS_KEY:
                raise ValueError(f"key {key_name(key)} is reserved for the dataset's frame index")
            if (
                not isinstance(value, torch.Tensor)
                or value.is_nested
                or value.layout != torch.strided
            ):
                raise ValueError(
                    f"leaf {key_name(key)} is a {type(value).__name__}: only dense tensors can "
                    "be stored (no strings or other non-tensor data)"
                )
            if math.prod(value.shape[1:]) == 0:
                raise ValueError(
                    f"leaf {key_name(key)} has no elements per step: {list(value.shape)}"
                )
            leaves[key] = value
        missing = [key_name(key) for key in self.required_keys if key not in leaves]
        if missing:
            raise ValueError(f"episode lacks the transition keys {missing}")
        self._check_layout(leaves)

        done = leaves[DONE_KEY].reshape(length, -1).any(-1)
        if not bool(done[-1]):
            raise ValueError(
                "the last step of an episode must be done (mark an episode cut short as "
                "truncated and done at its last step)"
            )
        inner = torch.nonzero(done[:-1]).flatten()
        if inner.numel():
            raise ValueError(
                f"step {int(inner[0])} of {length} is done before the last step: this holds more "
                "than one episode; cut it with split_episodes or EpisodeRecorder"
            )
        reward = leaves[REWARD_KEY]
        if reward.dtype == torch.bool or reward.dtype.is_complex:
            raise ValueError(f"reward must be a real number tensor, got dtype {reward.dtype}")
        episode_return = float(reward.detach().double().sum())
        if not math.isfinite(episode_return):
            raise ValueError(f"episode return is {episode_return}: a reward is not finite")
        return leaves, episode_return

    def _check_layout(self, leaves: Mapping[tuple[str, ...], torch.Tensor]) -> None:
        expected = self._stored
        if not expected:
            if self.frame_keys is not None:
                frame_keys(leaves, self.frame_keys)
            return
        extra = sorted(key_name(key) for key in leaves.keys() - expected.keys())
        absent = sorted(key_name(key) for key in expected.keys() - leaves.keys())
        if extra or absent:
            raise ValueError(
                f"episode keys differ from the dataset's: extra {extra}, missing {absent}"
            )
        for key, value in leaves.items():
            leaf = expected[key]
            got = (dtype_name(value.dtype), list(value.shape[1:]))
            if got != (leaf["dtype"], leaf["shape"]):
                raise ValueError(
                    f"leaf {key_name(key)} has dtype {got[0]} and step shape {got[1]}, the "
                    f"dataset stores dtype {leaf['dtype']} and step shape {leaf['shape']}"
                )


def _raw(tensor: torch.Tensor) -> np.ndarray:
    """Returns a tensor's bytes as a flat uint8 array (a copy only if it is not contiguous)."""
    data = tensor.detach().to("cpu").contiguous().reshape(-1).view(torch.uint8)
    return data.numpy()


def check_sizes(path: Path, files: Sequence[Mapping[str, Any]], sizes: Sequence[int]) -> None:
    """Checks that every data file exists and holds at least its committed bytes.

    Files are only stat'ed, never mapped or written: a short file is reported here instead of
    being silently re-extended with zeros by a memory map.

    Raises:
        DatasetNotFoundError: if a data file is missing.
        DatasetError: if a data file is shorter than the index records.
    """
    for entry, size in zip(files, sizes, strict=True):
        file = path / entry["file"]
        try:
            actual = file.stat().st_size
        except FileNotFoundError:
            raise DatasetNotFoundError(
                f"dataset {str(path)!r} is damaged: data file {entry['file']!r} is missing"
            ) from None
        # Longer is fine: the tail is an episode whose commit never happened.
        if actual < size:
            raise DatasetError(
                f"dataset {str(path)!r} is damaged: {entry['file']!r} holds {actual} bytes, "
                f"{INDEX_FILE} records {size} (the file was truncated)"
            )
