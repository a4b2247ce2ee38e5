"""The on-disk format of an expert dataset (schema 2): ``meta.json``, the files, the errors.

A dataset is a folder::

    PATH/
      meta.json                     # the dataset-level facts and the layout of the files below
      episodes.idx                  # the episode index: one fixed-size record per committed episode
      data/action.memmap            # "rows" files: one raw file per TensorDict leaf (no header),
      data/next/reward.memmap       # batch dimension = transitions, named as ``TensorDict.memmap``
      ...                           # names them
      data/observation.frames       # "frames" files: each frame of a frame-stacked observation once
      data/observation.offsets      # int64 [transitions, 2]: where the stack of ``observation`` and
                                    # of ``("next", "observation")`` starts among the frames
      .lock                         # held (``flock``) while a writer has the folder open

``meta.json`` is written when the dataset is made, once more when its first episode fixes the
layout of the files, and again only when a later writer adds new ``user_metadata``: its size
does not depend on the number of episodes. The episodes are in ``episodes.idx``
(:mod:`hybrid_torchrl.data.index`): committing an episode appends its bytes to every data file,
fsyncs them, then appends and fsyncs one record (the commit point) that holds the episode's end,
its return and a 32-byte digest of its bytes in every file, so appending costs the same at the
100,000th episode as at the first. Bytes past the last record belong to an episode whose
commit never happened: readers ignore them and the next writer cuts them off.

Frame-stacked observations (a leaf and its ``("next", ...)`` twin of per-step shape
``[K, *frame]`` with at least two dimensions, e.g. Gopher's ``uint8 [4, 84, 84]``) are stored as
frames (:mod:`hybrid_torchrl.data.frames`): each distinct frame once and two offsets per
transition, from which a stack is rebuilt exactly when it is read.

The digests are BLAKE3-256 (the ``blake3`` package, Rust with SIMD): one core hashes faster than
a disk reads or writes, so verifying a dataset and writing one are limited by the disk, not by the
hash. ``meta.json`` names the algorithm of each dataset (``checksum_algorithm``); datasets written
before BLAKE3 was adopted hold BLAKE2b-256 digests (hashlib's, a few times slower than a disk
here) and are read, verified and appended to with BLAKE2b. The layout of the files is the same
for both, which is why the schema version did not change; a reader that does not know an
algorithm refuses the dataset, naming it.

Schema 1 datasets (one ``meta.json`` rewritten per episode, SHA-256, stacks stored whole) still
open, read-only (:mod:`hybrid_torchrl.data.legacy`); ``hybrid-torchrl dataset upgrade PATH``
converts them (:mod:`hybrid_torchrl.data.upgrade`).

``meta.json`` holds only JSON; nothing in a dataset is ever unpickled.
"""

from __future__ import annotations

import errno
import importlib.metadata
import json
import math
import os
import re
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

SOURCES = ("human", "human_proxy", "rl_expert", "agent")
"""Where recorded play came from: a person (``human``), a scripted stand-in for one
(``human_proxy``), an RL expert (``rl_expert``), or any other agent under evaluation (``agent``)."""


def package_version() -> str:
    """The installed hybrid-torchrl's version, stored in every dataset's metadata."""
    try:
        return importlib.metadata.version("hybrid-torchrl")
    except importlib.metadata.PackageNotFoundError:  # a source tree on sys.path, not installed
        return "unknown"


FORMAT_NAME = "hybrid_torchrl.expert_dataset"
"""The ``"format"`` field of every ``meta.json``: tells a dataset folder from any other folder."""

SCHEMA_VERSION = 2
"""The ``meta.json`` schema this code writes, and the newest one it reads."""

LEGACY_SCHEMA_VERSION = 1
"""The older schema this code still reads (read-only) and upgrades."""

META_FILE = "meta.json"
DATA_DIR = "data"
LOCK_FILE = ".lock"
INDEX_FILE = "episodes.idx"

CHECKSUM_ALGORITHM = "blake3-256"
"""The checksums of a new schema 2 dataset: BLAKE3 (the ``blake3`` package) with a 32-byte digest."""

CHECKSUM_ALGORITHMS = (CHECKSUM_ALGORITHM, "blake2b-256")
"""The checksums a schema 2 dataset may record: BLAKE3-256, or hashlib's BLAKE2b with a 32-byte
digest (datasets written before BLAKE3)."""

LEGACY_CHECKSUM_ALGORITHM = "sha256"
"""The checksums of schema 1."""

ROWS, FRAMES, OFFSETS = "rows", "frames", "offsets"
"""The kinds of data file: one row per transition, frames of a stacked observation, and the
two frame offsets of each transition."""

OFFSETS_KEY = "_frame_offsets"
"""Where the frame offsets live in a dataset's storage TensorDict (never in :attr:`td`)."""

# Keys of ``("next", ...)`` that are not observations: they make up neither spec.
NON_OBSERVATION_KEYS = frozenset({"reward", "done", "terminated", "truncated"})

_KEY_PART = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_-]*$")
_DATASET_ID = re.compile(r"^[0-9a-f]{32}$")


class DatasetError(ValueError):
    """A folder is not a readable expert dataset: damaged, not a dataset, or a newer schema.

    Also raised, naming the file, when writing fails because the disk is full or the file-size
    limit is reached; the dataset then still holds every episode committed before.
    """


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """A dataset folder, its ``meta.json`` or one of its data files does not exist."""


def write_error(path: Path, file: Path | str, error: OSError) -> DatasetError:
    """Returns the :class:`DatasetError` for an ``OSError`` raised while writing ``file``."""
    if error.errno == errno.ENOSPC:
        why = "no space left on the device"
    elif error.errno == errno.EFBIG:
        why = "the file-size limit was reached"
    elif error.errno == errno.EDQUOT:
        why = "the disk quota was exceeded"
    else:
        why = os.strerror(error.errno) if error.errno else str(error)
    return DatasetError(
        f"writing {str(file)!r} of dataset {str(path)!r} failed: {why} ({error}); the episode "
        "was not committed and every earlier episode is kept"
    )


def check_source(source: object) -> str:
    """Returns ``source`` if it is one of :data:`SOURCES`.

    Raises:
        ValueError: naming the bad value and the accepted ones.
    """
    if not isinstance(source, str) or source not in SOURCES:
        raise ValueError(
            f"source must be one of {', '.join(map(repr, SOURCES))}, got {source!r}"
            " (scripted stand-ins for people are 'human_proxy')."
        )
    return source


def key_tuple(key: str | tuple[str, ...]) -> tuple[str, ...]:
    """Returns a TensorDict key as a tuple of names."""
    return (key,) if isinstance(key, str) else tuple(key)


def key_name(key: str | tuple[str, ...]) -> str:
    """Returns the display name of a key: its parts joined by dots, e.g. ``next.reward``."""
    return ".".join(key_tuple(key))


def check_key(key: tuple[str, ...]) -> tuple[str, ...]:
    """Returns ``key`` if each part is a plain file name (letters, digits, ``_`` and ``-``).

    Keys become file paths under ``data/``; dots are kept for display names and path separators,
    empty names and ``..`` would escape the folder.

    Raises:
        ValueError: naming the key.
    """
    for part in key:
        if not isinstance(part, str) or not _KEY_PART.match(part):
            raise ValueError(
                f"key {key!r} cannot be stored: each part must be letters, digits, '_' or '-' "
                f"(and not start with '-'), got part {part!r}."
            )
    return key


def leaf_file(key: tuple[str, ...], suffix: str = "memmap") -> str:
    """Returns the path of a leaf's file relative to the dataset folder."""
    return "/".join((DATA_DIR, *key[:-1], f"{key[-1]}.{suffix}"))


def next_key(key: tuple[str, ...]) -> tuple[str, ...]:
    """Returns the ``("next", ...)`` twin of a root key."""
    return ("next", *key)


def dtype_name(dtype: torch.dtype) -> str:
    """Returns the JSON name of a dtype, e.g. ``"float32"``."""
    return str(dtype).removeprefix("torch.")


def dtype_from_name(name: object) -> torch.dtype:
    """Returns the dtype named ``name`` (as written by :func:`dtype_name`).

    Raises:
        ValueError: if ``name`` does not name a torch dtype.
    """
    dtype = getattr(torch, name, None) if isinstance(name, str) else None
    if not isinstance(dtype, torch.dtype):
        raise ValueError(f"unknown dtype {name!r}")
    return dtype


def fsync_dir(directory: Path) -> None:
    """Flushes a folder's entries (new or renamed files) to disk."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(file: Path, content: Mapping[str, Any]) -> None:
    """Writes ``content`` to ``file`` so that a reader sees either the old or the new file whole.

    Temp file in the same folder, fsync, ``os.replace``, fsync of the folder.
    """
    text = json.dumps(content, indent=1, allow_nan=False)
    temp = file.with_name(f".{file.name}.tmp")
    with open(temp, "w", encoding="utf-8") as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temp, file)
    fsync_dir(file.parent)


def check_json(value: Any, what: str) -> Any:
    """Returns ``value`` if it is plain JSON (finite numbers, string keys), else raises ValueError."""
    try:
        json.dumps(value, allow_nan=False)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{what} must be plain JSON (dicts, lists, str, finite numbers): {error}"
        ) from None
    return value


def load_meta_json(path: Path) -> dict[str, Any]:
    """Reads ``PATH/meta.json`` and checks what every schema shares: format, version, byte order.

    Raises:
        DatasetNotFoundError: if ``path`` or its ``meta.json`` does not exist.
        DatasetError: if ``meta.json`` is not a dataset's or is of a newer schema.
    """
    if not path.exists():
        raise DatasetNotFoundError(f"dataset folder {str(path)!r} does not exist")
    if not path.is_dir():
        raise DatasetError(f"{str(path)!r} is not a dataset: expected a folder, found a file")
    meta_path = path / META_FILE
    if not meta_path.is_file():
        raise DatasetNotFoundError(
            f"{str(path)!r} is not a dataset: it has no {META_FILE} (was it written by "
            "ExpertDataset.writer?)"
        )
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DatasetError(f"{str(meta_path)!r} is not valid JSON: {error}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise DatasetError(
            f'{str(path)!r} is not a dataset: {META_FILE} has no "format": {FORMAT_NAME!r}'
        )
    version = meta.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise DatasetError(f"{str(meta_path)!r}: bad schema_version {version!r}")
    if version > SCHEMA_VERSION:
        raise DatasetError(
            f"{str(path)!r} was written with dataset schema {version}, newer than the schema "
            f"{SCHEMA_VERSION} this version of hybrid-torchrl reads: upgrade hybrid-torchrl."
        )
    if meta.get("byte_order") != sys.byteorder:
        raise DatasetError(
            f"{str(meta_path)!r}: the data is {meta.get('byte_order')!r}-endian, this machine "
            f"reads {sys.byteorder!r}-endian memory maps"
        )
    algorithm = meta.get("checksum_algorithm")
    expected = CHECKSUM_ALGORITHMS if version == SCHEMA_VERSION else (LEGACY_CHECKSUM_ALGORITHM,)
    if algorithm not in expected:
        raise DatasetError(
            f"{str(meta_path)!r}: unknown checksum_algorithm {algorithm!r} for schema {version} "
            f"(this version of hybrid-torchrl reads {', '.join(map(repr, expected))})"
        )
    return meta


def read_meta(path: Path) -> dict[str, Any]:
    """Reads and checks a schema 2 ``PATH/meta.json`` without touching any other file.

    Returns:
        The parsed ``meta.json``, checked for structure and internal consistency.

    Raises:
        DatasetNotFoundError: if ``path`` or its ``meta.json`` does not exist.
        DatasetError: if ``meta.json`` is not a dataset's, not of schema 2, or inconsistent.
    """
    meta = load_meta_json(path)
    if meta["schema_version"] != SCHEMA_VERSION:
        raise DatasetError(
            f"dataset {str(path)!r} is of schema {meta['schema_version']}: it opens read-only; "
            f"run `hybrid-torchrl dataset upgrade {path}` to convert it to schema "
            f"{SCHEMA_VERSION} before writing to it"
        )
    try:
        check_structure(meta)
    except (KeyError, TypeError, ValueError) as error:
        raise DatasetError(f"{str(path / META_FILE)!r} is inconsistent: {error}") from None
    return meta


def check_structure(meta: Mapping[str, Any]) -> None:
    """Checks the fields of a schema 2 ``meta.json``; raises KeyError, TypeError or ValueError."""
    check_source(meta["source"])
    if not isinstance(meta["env_id"], str) or not meta["env_id"]:
        raise ValueError(f"env_id must be a non-empty string, got {meta['env_id']!r}")
    if not isinstance(meta["dataset_id"], str) or not _DATASET_ID.match(meta["dataset_id"]):
        raise ValueError(f"dataset_id must be 32 hex digits, got {meta['dataset_id']!r}")
    if meta["index_file"] != INDEX_FILE:
        raise ValueError(f"index_file must be {INDEX_FILE!r}, got {meta['index_file']!r}")
    files = meta["files"]
    if not isinstance(files, list):
        raise TypeError("files must be a list")
    names: set[str] = set()
    keys: set[tuple[str, ...]] = set()
    frames: set[str] = set()
    for entry in files:
        kind = entry["kind"]
        dtype_from_name(entry["dtype"])
        shape = entry["shape"]
        if not isinstance(shape, list) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d > 0 for d in shape
        ):
            raise ValueError(f"file {entry['file']!r} has shape {shape!r}")
        if kind == ROWS:
            key = check_key(tuple(entry["key"]))
            expected = leaf_file(key)
            stored = [key]
        elif kind == FRAMES:
            key = check_key(tuple(entry["key"]))
            stack = entry["stack"]
            if not isinstance(stack, int) or isinstance(stack, bool) or stack < 1:
                raise ValueError(f"file {entry['file']!r} has stack {stack!r}")
            expected = leaf_file(key, FRAMES)
            stored = [key, next_key(key)]
            frames.add(expected)
        elif kind == OFFSETS:
            key = check_key(tuple(entry["key"]))
            expected = leaf_file(key, OFFSETS)
            if entry["dtype"] != "int64" or shape != [2] or entry["of"] != leaf_file(key, FRAMES):
                raise ValueError(f"offsets file {entry['file']!r} is malformed")
            stored = []
        else:
            raise ValueError(f"file {entry.get('file')!r} has unknown kind {kind!r}")
        if entry["file"] != expected:
            raise ValueError(f"{kind} entry of {key_name(key)} names file {entry['file']!r}")
        if entry["file"] in names:
            raise ValueError(f"file {entry['file']!r} is listed twice")
        names.add(entry["file"])
        for stored_key in stored:
            if stored_key in keys:
                raise ValueError(f"key {key_name(stored_key)} is stored twice")
            keys.add(stored_key)
    for entry in files:
        if entry["kind"] == OFFSETS and entry["of"] not in frames:
            raise ValueError(f"offsets file {entry['file']!r} has no frames file")
    if len([e for e in files if e["kind"] == OFFSETS]) != len(frames):
        raise ValueError("every frames file needs exactly one offsets file")


def file_row_bytes(entry: Mapping[str, Any]) -> int:
    """Returns the bytes of one row (a transition, or a frame for a frames file)."""
    return math.prod(entry["shape"]) * dtype_from_name(entry["dtype"]).itemsize


def stored_leaves(files: Iterable[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Returns the TensorDict leaves a dataset holds: key, dtype and per-transition shape."""
    leaves = []
    for entry in files:
        if entry["kind"] == ROWS:
            leaves.append(
                {"key": list(entry["key"]), "dtype": entry["dtype"], "shape": entry["shape"]}
            )
        elif entry["kind"] == FRAMES:
            shape = [entry["stack"], *entry["shape"]]
            for key in (tuple(entry["key"]), next_key(tuple(entry["key"]))):
                leaves.append({"key": list(key), "dtype": entry["dtype"], "shape": shape})
    return leaves


def spec_entries(
    leaves: Iterable[Mapping[str, Any]],
) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, Any]]]:
    """Returns the observation and action specs (dtype and per-transition shape per key).

    Observations are the ``("next", ...)`` leaves other than reward and done flags, as in a torchrl
    env's ``observation_spec``; actions are the ``"action"`` leaves.
    """
    observations: dict[str, dict[str, Any]] = {}
    actions: dict[str, dict[str, Any]] = {}
    for leaf in leaves:
        key = tuple(leaf["key"])
        entry = {"dtype": leaf["dtype"], "shape": list(leaf["shape"])}
        if key[0] == "next" and len(key) > 1 and key[1] not in NON_OBSERVATION_KEYS:
            observations[key_name(key[1:])] = entry
        elif key[0] == "action":
            actions[key_name(key)] = entry
    return observations, actions
