"""The episode index of a schema 2 dataset, and the streaming verification of its files.

``episodes.idx`` is a flat array of fixed-size little-endian records, one per committed episode,
in order (no header: ``meta.json`` gives the layout)::

    end         uint64                  transitions in the dataset up to this episode's end
    frames_end  uint64[F]               frames in each frames file up to this episode's end
    return      float64                 the episode's undiscounted return
    digest      uint8[files, 32]        the digest of the episode's bytes in each data file, by
                                        the dataset's ``checksum_algorithm`` (BLAKE3-256, or
                                        BLAKE2b-256 in datasets written before BLAKE3)
    check       uint8[16]               BLAKE2b-128 of this record's other bytes and its number,
                                        keyed with the dataset's id

A record is appended and fsynced after the episode's bytes are fsynced in every data file: it is
the commit. The number of committed episodes is the index size divided by the record size, so a
reader learns it from one ``stat`` and checks the last record only (O(1) in the number of
episodes); a partial record at the end is an append that never completed and is ignored. The
``check`` field catches a damaged record, and one copied from another dataset or another place.

The ``check`` stays BLAKE2b-128 whatever the digests' algorithm: it covers a record of a few
hundred bytes, where hashlib's BLAKE2b costs about a microsecond and takes the dataset's 16-byte
id as its key directly, and a record is then checked the same way in every schema 2 dataset.
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Protocol

import blake3
import numpy as np

from hybrid_torchrl.data.meta import (
    CHECKSUM_ALGORITHMS,
    FRAMES,
    INDEX_FILE,
    DatasetError,
    DatasetNotFoundError,
    file_row_bytes,
)

DIGEST_SIZE = 32
CHECK_SIZE = 16
VERIFY_CHUNK = 8 << 20
# Verification splits files into pieces of about this size, read and hashed by parallel threads
# (reads and both hashes release the GIL), so that a single large frames file still uses every core.
VERIFY_PIECE = 64 << 20


def record_dtype(num_files: int, num_frame_files: int) -> np.dtype:
    """Returns the numpy dtype of one index record for a layout of ``num_files`` data files."""
    fields: list[tuple[Any, ...]] = [("end", "<u8")]
    if num_frame_files:
        fields.append(("frames_end", "<u8", (num_frame_files,)))
    fields += [
        ("return", "<f8"),
        ("digest", "u1", (num_files, DIGEST_SIZE)),
        ("check", "u1", (CHECK_SIZE,)),
    ]
    return np.dtype(fields)


class Hasher(Protocol):
    """What :func:`new_hasher` returns: ``hashlib``'s interface, which ``blake3`` shares."""

    def update(self, data: Any, /) -> object: ...

    def digest(self) -> bytes: ...


def new_hasher(algorithm: str) -> Hasher:
    """Returns an empty hasher for a ``checksum_algorithm`` of :data:`CHECKSUM_ALGORITHMS`.

    Both release the GIL while they hash a large buffer, so threads hash in parallel.

    Raises:
        DatasetError: naming an unknown algorithm.
    """
    if algorithm == "blake3-256":
        return blake3.blake3()
    if algorithm == "blake2b-256":
        return hashlib.blake2b(digest_size=DIGEST_SIZE)
    raise DatasetError(
        f"unknown checksum_algorithm {algorithm!r} (known: "
        f"{', '.join(map(repr, CHECKSUM_ALGORITHMS))})"
    )


def digest(data: Any, algorithm: str) -> bytes:
    """Returns the 32-byte digest of a bytes-like object by ``algorithm``."""
    hasher = new_hasher(algorithm)
    hasher.update(data)
    return hasher.digest()


def record_check(key: bytes, number: int, record: np.ndarray) -> bytes:
    """Returns the ``check`` field of record ``number`` (its other fields already set)."""
    body = record.tobytes()[:-CHECK_SIZE]
    return hashlib.blake2b(
        number.to_bytes(8, "little") + body, digest_size=CHECK_SIZE, key=key
    ).digest()


def seal(key: bytes, number: int, record: np.ndarray) -> None:
    """Sets the ``check`` field of ``record`` (a 0-d structured array), numbered ``number``."""
    record["check"] = np.frombuffer(record_check(key, number, record), dtype=np.uint8)


class EpisodeIndex:
    """Reads the index of a schema 2 dataset described by ``meta``; never writes.

    Args:
        path: the dataset folder.
        meta: its checked ``meta.json``.
    """

    def __init__(self, path: Path, meta: Mapping[str, Any]) -> None:
        self.path = path
        self.file = path / INDEX_FILE
        self.files = list(meta["files"])
        self.frame_files = [entry for entry in self.files if entry["kind"] == FRAMES]
        self.dtype = record_dtype(len(self.files), len(self.frame_files))
        self.key = bytes.fromhex(meta["dataset_id"])
        self.algorithm: str = meta["checksum_algorithm"]
        new_hasher(self.algorithm)  # an unknown algorithm is refused before any file is read

    def committed(self) -> int:
        """Returns the number of whole records (committed episodes), from the file's size."""
        try:
            size = self.file.stat().st_size
        except FileNotFoundError:
            raise DatasetNotFoundError(
                f"dataset {str(self.path)!r} is damaged: its episode index {INDEX_FILE!r} is "
                "missing"
            ) from None
        return size // self.dtype.itemsize

    def read(self, start: int, stop: int) -> np.ndarray:
        """Returns records ``[start, stop)`` as a structured array (not checked)."""
        count = stop - start
        with open(self.file, "rb", buffering=0) as handle:
            handle.seek(start * self.dtype.itemsize)
            data = handle.read(count * self.dtype.itemsize)
        if len(data) != count * self.dtype.itemsize:
            raise DatasetError(
                f"dataset {str(self.path)!r} is damaged: {INDEX_FILE!r} shrank while being read"
            )
        return np.frombuffer(data, dtype=self.dtype, count=count)

    def check(self, records: np.ndarray, first: int = 0) -> None:
        """Checks each record's ``check`` field; ``records[i]`` is record ``first + i``.

        Raises:
            DatasetError: naming the first damaged record.
        """
        for offset in range(len(records)):
            number = first + offset
            if (
                record_check(self.key, number, records[offset])
                != records[offset]["check"].tobytes()
            ):
                raise self._damaged(number, "its check does not match its contents")

    def last(self, count: int) -> np.ndarray | None:
        """Returns the checked last of ``count`` records (``None`` for an empty index)."""
        if count == 0:
            return None
        record = self.read(count - 1, count)
        self.check(record, count - 1)
        self._check_values(record, count - 1)
        return record[0]

    def read_all(self, count: int, *, check: bool) -> np.ndarray:
        """Returns the first ``count`` records, their structure checked (and, with ``check``,
        every record's ``check`` field).

        Raises:
            DatasetError: naming the first damaged record.
        """
        records = self.read(0, count)
        if check:
            self.check(records)
        self._check_values(records, 0)
        return records

    def _check_values(self, records: np.ndarray, first: int) -> None:
        ends = records["end"].astype(np.int64)
        starts = np.concatenate([[0], ends[:-1]]) if first == 0 else None
        if starts is not None:
            bad = np.flatnonzero(ends <= starts)
            if bad.size:
                raise self._damaged(int(bad[0]), "it ends before it starts")
        if records.dtype.names and "frames_end" in records.dtype.names and first == 0:
            frames = records["frames_end"].astype(np.int64)
            previous = np.concatenate([np.zeros((1, frames.shape[1]), np.int64), frames[:-1]])
            bad = np.flatnonzero((frames <= previous).any(axis=1))
            if bad.size:
                raise self._damaged(int(bad[0]), "its frames end before they start")
        bad = np.flatnonzero(~np.isfinite(records["return"]))
        if bad.size:
            raise self._damaged(first + int(bad[0]), "its return is not finite")

    def _damaged(self, number: int, why: str) -> DatasetError:
        return DatasetError(
            f"dataset {str(self.path)!r} is damaged: record {number} of {INDEX_FILE!r} is bad "
            f"({why})"
        )


def file_bounds(
    entry: Mapping[str, Any], records: np.ndarray, frame_slot: int | None
) -> np.ndarray:
    """Returns the byte end of each episode in a data file (cumulative, int64)."""
    if entry["kind"] == FRAMES:
        assert frame_slot is not None
        rows = records["frames_end"][:, frame_slot].astype(np.int64)
    else:
        rows = records["end"].astype(np.int64)
    return rows * file_row_bytes(entry)


def required_sizes(files: Sequence[Mapping[str, Any]], last: np.ndarray | None) -> list[int]:
    """Returns the committed length in bytes of each data file, from the last record."""
    sizes = []
    slot = 0
    for entry in files:
        if last is None:
            sizes.append(0)
        elif entry["kind"] == FRAMES:
            sizes.append(int(last["frames_end"][slot]) * file_row_bytes(entry))
            slot += 1
        else:
            sizes.append(int(last["end"]) * file_row_bytes(entry))
    return sizes


def verify_files(path: Path, index: EpisodeIndex, records: np.ndarray) -> None:
    """Re-hashes every episode's bytes in every data file and compares them with ``records``.

    Files are read sequentially in large chunks, never mapped, in pieces hashed by parallel
    threads.

    Raises:
        DatasetError: naming the file and the first episode whose bytes changed.
    """
    if len(records) == 0:
        return
    tasks = []
    slot = 0
    for position, entry in enumerate(index.files):
        frame_slot = None
        if entry["kind"] == FRAMES:
            frame_slot, slot = slot, slot + 1
        bounds = file_bounds(entry, records, frame_slot)
        starts = np.concatenate([[0], bounds[:-1]])
        first = 0
        while first < len(records):
            # Whole episodes up to about VERIFY_PIECE bytes (at least one).
            limit = starts[first] + VERIFY_PIECE
            last = max(first + 1, int(np.searchsorted(bounds, limit, side="right")))
            tasks.append((position, entry["file"], first, starts[first:last], bounds[first:last]))
            first = last
    digests = records["digest"]
    workers = max(1, min(len(tasks), os.cpu_count() or 1))

    def run(task: tuple[Any, ...]) -> tuple[int, int] | None:
        position, name, first, starts, ends = task
        bad = _verify_piece(
            path / name, starts, ends, digests[first : first + len(ends), position], index.algorithm
        )
        return None if bad is None else (position, first + bad)

    if workers == 1:
        failures = [run(task) for task in tasks]
    else:
        with ThreadPoolExecutor(workers) as pool:
            failures = list(pool.map(run, tasks))
    failures = [failure for failure in failures if failure is not None]
    if failures:
        position, episode = min(failures)
        name = index.files[position]["file"]
        start = 0 if episode == 0 else int(records["end"][episode - 1])
        raise DatasetError(
            f"dataset {str(path)!r} is damaged: checksum mismatch in {name!r} for episode "
            f"{episode} (transitions {start}..{int(records['end'][episode]) - 1})"
        )


def _verify_piece(
    file: Path, starts: np.ndarray, ends: np.ndarray, expected: np.ndarray, algorithm: str
) -> int | None:
    """Hashes episodes ``[starts[i], ends[i])`` of ``file``; returns the first bad one's position."""
    begin, finish = int(starts[0]), int(ends[-1])
    buffer = bytearray(min(VERIFY_CHUNK, max(finish - begin, 1)))
    view = memoryview(buffer)
    hasher = new_hasher(algorithm)
    episode = 0
    position = begin
    with open(file, "rb", buffering=0) as handle:
        os.posix_fadvise(handle.fileno(), begin, finish - begin, os.POSIX_FADV_SEQUENTIAL)
        handle.seek(begin)
        while position < finish:
            count = handle.readinto(view[: min(len(buffer), finish - position)])
            if not count:
                # Shorter than the index says: the size check on opening reports it.
                return episode
            chunk_start = position
            position += count
            offset = 0
            while episode < len(ends) and int(ends[episode]) <= position:
                cut = int(ends[episode]) - chunk_start
                hasher.update(view[offset:cut])
                if hasher.digest() != expected[episode].tobytes():
                    return episode
                hasher = new_hasher(algorithm)
                offset = cut
                episode += 1
            hasher.update(view[offset:count])
    return None if episode == len(ends) else episode


def total_bytes(files: Sequence[Mapping[str, Any]], last: np.ndarray | None) -> int:
    """Returns the committed bytes of all data files."""
    return int(math.fsum(required_sizes(files, last)))
