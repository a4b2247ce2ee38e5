"""Converting a schema 1 dataset to schema 2 in place, safely at any point of a crash.

The conversion leaves every schema 1 file as it is until the new ``meta.json`` replaces the old
one (``os.replace``, the single commit point):

1. the whole schema 1 dataset is verified (SHA-256); a damaged one is refused, untouched;
2. the new files are written beside the old ones under names schema 1 never uses: the episode
   index ``episodes.idx`` and, for frame-stacked keys, ``data/<key>.frames`` and
   ``data/<key>.offsets``; a "rows" file of schema 1 already holds schema 2's bytes and is kept
   as it is (only hashed, with BLAKE3);
3. everything is fsynced, then the schema 2 ``meta.json`` replaces the schema 1 one;
4. the schema 1 files schema 2 does not use (whole frame stacks) are deleted.

Killed before step 3, the folder is the schema 1 dataset it was (the new files are ignored and a
new run overwrites them); killed after it, it is the schema 2 dataset, and running the upgrade
again finishes step 4 (``meta.json`` lists the files still to delete).
"""

from __future__ import annotations

import copy
import fcntl
import os
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from hybrid_torchrl.data.frames import encode_stacks, frame_keys
from hybrid_torchrl.data.index import digest, record_dtype, seal
from hybrid_torchrl.data.legacy import (
    check_legacy_files,
    open_legacy,
    read_legacy_meta,
    verify_legacy_checksums,
)
from hybrid_torchrl.data.meta import (
    CHECKSUM_ALGORITHM,
    FRAMES,
    INDEX_FILE,
    LEGACY_SCHEMA_VERSION,
    LOCK_FILE,
    META_FILE,
    OFFSETS,
    ROWS,
    SCHEMA_VERSION,
    DatasetError,
    fsync_dir,
    leaf_file,
    load_meta_json,
    next_key,
    package_version,
    read_meta,
    spec_entries,
    stored_leaves,
    write_error,
    write_json_atomic,
)

OBSOLETE_FIELD = "upgrade_obsolete_files"


def upgrade(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Converts the dataset at ``path`` from schema 1 to schema 2 (see the module docstring).

    Returns:
        ``{"from": version, "to": 2, "episodes": ..., "transitions": ..., "bytes_before": ...,
        "bytes_after": ...}``; ``"from"`` is 2 for a dataset already of schema 2 (then only
        unfinished clean-up is done).

    Raises:
        DatasetNotFoundError, DatasetError: as :meth:`ExpertDataset.open`, for a damaged dataset
            (nothing is written then) or a failed write (naming the file; the dataset stays
            schema 1).
        ValueError: another process is writing to the dataset.
    """
    path = Path(path)
    version = load_meta_json(path)["schema_version"]
    lock = _lock(path)
    try:
        if version == SCHEMA_VERSION:
            meta = read_meta(path)
            _delete_obsolete(path, meta)
            size = sum(_size(path / entry["file"]) for entry in meta["files"])
            return {
                "from": SCHEMA_VERSION,
                "to": SCHEMA_VERSION,
                "bytes_before": size,
                "bytes_after": size,
            }
        old = read_legacy_meta(path)
        check_legacy_files(path, old)
        verify_legacy_checksums(path, old)
        bytes_before = sum(leaf["nbytes"] for leaf in old["leaves"])
        try:
            meta = _convert(path, old)
        except OSError as error:
            raise write_error(path, getattr(error, "filename", None) or path, error) from error
        _delete_obsolete(path, meta)
        after = read_meta(path)
        bytes_after = sum(_size(path / entry["file"]) for entry in after["files"])
        return {
            "from": LEGACY_SCHEMA_VERSION,
            "to": SCHEMA_VERSION,
            "episodes": old["num_episodes"],
            "transitions": old["num_transitions"],
            "bytes_before": bytes_before,
            "bytes_after": bytes_after + _size(path / INDEX_FILE),
        }
    finally:
        os.close(lock)


def _size(file: Path) -> int:
    return file.stat().st_size if file.exists() else 0


def _lock(path: Path) -> int:
    fd = os.open(path / LOCK_FILE, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise ValueError(f"dataset {str(path)!r} is being written by another process") from None
    return fd


def _convert(path: Path, old: dict[str, Any]) -> dict[str, Any]:
    """Writes the schema 2 files beside the schema 1 ones and commits the new ``meta.json``."""
    _, td = open_legacy(path, verify=False)
    leaves = {tuple(leaf["key"]): td.get(tuple(leaf["key"])) for leaf in old["leaves"]}
    stacked = set(frame_keys(leaves, None)) if leaves else set()
    files: list[dict[str, Any]] = []
    for leaf in old["leaves"]:
        key = tuple(leaf["key"])
        if key in stacked:
            files.append(
                {
                    "kind": FRAMES,
                    "file": leaf_file(key, FRAMES),
                    "key": list(key),
                    "dtype": leaf["dtype"],
                    "shape": leaf["shape"][1:],
                    "stack": leaf["shape"][0],
                }
            )
            files.append(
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
            files.append(
                {
                    "kind": ROWS,
                    "file": leaf["file"],
                    "key": list(key),
                    "dtype": leaf["dtype"],
                    "shape": leaf["shape"],
                }
            )
    meta = _new_meta(old, files)
    obsolete = [
        leaf["file"] for leaf in old["leaves"] if leaf["file"] not in {f["file"] for f in files}
    ]
    meta[OBSOLETE_FIELD] = obsolete

    key = bytes.fromhex(meta["dataset_id"])
    dtype = record_dtype(len(files), sum(entry["kind"] == FRAMES for entry in files))
    records = np.zeros(old["num_episodes"], dtype=dtype)
    new_fds: dict[str, int] = {}
    for entry in files:
        if entry["kind"] != ROWS:
            file = path / entry["file"]
            new_fds[entry["file"]] = os.open(file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        frames_end = [0] * sum(entry["kind"] == FRAMES for entry in files)
        for number, episode in enumerate(old["episodes"]):
            start, end = episode["start"], episode["end"]
            rows = td[start:end]
            slot = 0
            encoded: dict[tuple[str, ...], tuple[torch.Tensor, torch.Tensor]] = {}
            for position, entry in enumerate(files):
                entry_key = tuple(entry["key"])
                if entry["kind"] == ROWS:
                    chunk = _raw(rows.get(entry_key))
                elif entry["kind"] == FRAMES:
                    encoded[entry_key] = encode_stacks(
                        _tensor(rows.get(entry_key)),
                        _tensor(rows.get(next_key(entry_key))),
                        frames_end[slot],
                    )
                    chunk = _raw(encoded[entry_key][0])
                    frames_end[slot] += encoded[entry_key][0].shape[0]
                    slot += 1
                else:
                    chunk = _raw(encoded[entry_key][1])
                if entry["kind"] != ROWS:
                    os.write(new_fds[entry["file"]], chunk)
                records[number]["digest"][position] = np.frombuffer(
                    digest(chunk, CHECKSUM_ALGORITHM), np.uint8
                )
            records[number]["end"] = end
            if frames_end:
                records[number]["frames_end"] = frames_end
            records[number]["return"] = episode["return"]
            seal(key, number, records[number])
        for fd in new_fds.values():
            os.fsync(fd)
    finally:
        for fd in new_fds.values():
            os.close(fd)
    index_fd = os.open(path / INDEX_FILE, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        os.write(index_fd, records.tobytes())
        os.fsync(index_fd)
    finally:
        os.close(index_fd)
    for folder in {(path / entry["file"]).parent for entry in files} | {path}:
        fsync_dir(folder)
    # The commit point: before it the folder is the schema 1 dataset, after it schema 2.
    write_json_atomic(path / META_FILE, meta)
    return meta


def _new_meta(old: dict[str, Any], files: list[dict[str, Any]]) -> dict[str, Any]:
    now = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    meta = {
        name: copy.deepcopy(old[name])
        for name in (
            "format",
            "source",
            "env_id",
            "env_version",
            "policy_id",
            "created",
            "byte_order",
            "user_metadata",
        )
    }
    observation_spec, action_spec = spec_entries(stored_leaves(files))
    meta.update(
        {
            "schema_version": SCHEMA_VERSION,
            "dataset_id": uuid.uuid4().hex,
            "updated": now,
            "software": {**old["software"], "hybrid_torchrl": package_version()},
            "checksum_algorithm": CHECKSUM_ALGORITHM,
            "index_file": INDEX_FILE,
            "observation_spec": observation_spec,
            "action_spec": action_spec,
            "files": files,
            "upgraded_from": {
                "schema_version": LEGACY_SCHEMA_VERSION,
                "software": old["software"],
                "upgraded": now,
            },
        }
    )
    return meta


def _delete_obsolete(path: Path, meta: dict[str, Any]) -> None:
    """Deletes the schema 1 files listed in ``meta.json``, then drops the list."""
    obsolete = meta.get(OBSOLETE_FIELD)
    if obsolete is None:
        return
    used = {entry["file"] for entry in meta["files"]}
    for name in obsolete:
        if name in used or ".." in Path(name).parts or not name.startswith("data/"):
            raise DatasetError(f"{str(path / META_FILE)!r} lists {name!r} to delete")
        (path / name).unlink(missing_ok=True)
    fsync_dir(path)
    meta = {name: value for name, value in meta.items() if name != OBSOLETE_FIELD}
    write_json_atomic(path / META_FILE, meta)


def _tensor(value: TensorDictBase | torch.Tensor) -> torch.Tensor:
    return value.as_subclass(torch.Tensor) if isinstance(value, torch.Tensor) else value


def _raw(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().contiguous().reshape(-1).view(torch.uint8).numpy()
