"""Damaged or foreign folders fail to open with a clear error and are left exactly as they were."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.data import DatasetError, DatasetNotFoundError, ExpertDataset

from .conftest import synthetic_episode


def _snapshot(path: Path) -> dict[str, tuple[bytes, int]]:
    """Every file's bytes and modification time."""
    return {
        str(file.relative_to(path)): (file.read_bytes(), file.stat().st_mtime_ns)
        for file in sorted(path.rglob("*"))
        if file.is_file()
    }


def _truncate(path: Path) -> None:
    file = path / "data" / "next" / "observation.memmap"
    file.write_bytes(file.read_bytes()[:-16])


def _flip_byte(path: Path) -> None:
    file = path / "data" / "next" / "reward.memmap"
    data = bytearray(file.read_bytes())
    data[30] ^= 0x01
    file.write_bytes(bytes(data))


def _delete_leaf(path: Path) -> None:
    (path / "data" / "pixels.memmap").unlink()


def _delete_meta(path: Path) -> None:
    (path / "meta.json").unlink()


def _edit_meta(**changes: object) -> Callable[[Path], None]:
    def edit(path: Path) -> None:
        meta = json.loads((path / "meta.json").read_text())
        meta.update(changes)
        (path / "meta.json").write_text(json.dumps(meta))

    return edit


def _corrupt_json(path: Path) -> None:
    (path / "meta.json").write_text('{"format": "hybrid_torchrl.expert_dataset", ')


def _wrong_shape(path: Path) -> None:
    meta = json.loads((path / "meta.json").read_text())
    meta["files"][0]["shape"] = [0]
    (path / "meta.json").write_text(json.dumps(meta))


def _flip_index(offset: int) -> Callable[[Path], None]:
    def flip(path: Path) -> None:
        file = path / "episodes.idx"
        data = bytearray(file.read_bytes())
        data[offset % len(data)] ^= 0x01
        file.write_bytes(bytes(data))

    return flip


def _swap_records(path: Path) -> None:
    file = path / "episodes.idx"
    data = file.read_bytes()
    size = len(data) // 3
    file.write_bytes(data[size : 2 * size] + data[:size] + data[2 * size :])


def _delete_index(path: Path) -> None:
    (path / "episodes.idx").unlink()


def _other_dataset_id(path: Path) -> None:
    _edit_meta(dataset_id="0" * 32)(path)


DAMAGES = {
    "truncated file": (_truncate, DatasetError, r"next/observation\.memmap.*was truncated"),
    "flipped byte": (
        _flip_byte,
        DatasetError,
        r"checksum mismatch in 'data/next/reward\.memmap' for episode 1",
    ),
    "missing leaf": (_delete_leaf, DatasetNotFoundError, r"'data/pixels\.memmap' is missing"),
    "missing index": (
        _delete_index,
        DatasetNotFoundError,
        r"episode index 'episodes\.idx' is missing",
    ),
    "last record damaged": (_flip_index(-3), DatasetError, r"record 2 of 'episodes\.idx' is bad"),
    "first record damaged": (_flip_index(2), DatasetError, r"record 0 of 'episodes\.idx' is bad"),
    "records swapped": (_swap_records, DatasetError, r"record 0 of 'episodes\.idx' is bad"),
    "index of another dataset": (_other_dataset_id, DatasetError, r"record 2 of 'episodes\.idx'"),
    "missing meta": (_delete_meta, DatasetNotFoundError, r"is not a dataset: it has no meta\.json"),
    "newer schema": (
        _edit_meta(schema_version=3),
        DatasetError,
        r"schema 3, newer than the schema 2",
    ),
    "foreign meta": (_edit_meta(format="something-else"), DatasetError, "is not a dataset"),
    "broken json": (_corrupt_json, DatasetError, "is not valid JSON"),
    "unknown checksum": (
        _edit_meta(checksum_algorithm="crc32"),
        DatasetError,
        "unknown checksum_algorithm 'crc32'",
    ),
    "other byte order": (_edit_meta(byte_order="big"), DatasetError, "'big'-endian"),
    "bad source": (_edit_meta(source="robot"), DatasetError, "got 'robot'"),
    "inconsistent layout": (
        _wrong_shape,
        DatasetError,
        r"data/observation\.memmap' has shape \[0\]",
    ),
}


@pytest.mark.parametrize("name", list(DAMAGES))
def test_damaged_dataset_fails_and_is_untouched(
    small_dataset: Path, tmp_path: Path, name: str
) -> None:
    damage, error, message = DAMAGES[name]
    damaged = tmp_path / "damaged"
    shutil.copytree(small_dataset, damaged)
    damage(damaged)
    before = _snapshot(damaged)
    with pytest.raises(error, match=message) as caught:
        ExpertDataset.open(damaged)
    assert str(damaged) in str(caught.value)
    assert isinstance(caught.value, ValueError)
    # Failing to open writes nothing: no re-extended file, no repaired meta.json.
    assert _snapshot(damaged) == before
    # The writer refuses to append to it too, also without touching it.
    if name == "missing meta":
        error, message = ValueError, "not empty and not a dataset"
    with pytest.raises(error, match=message):
        ExpertDataset.writer(damaged, source="rl_expert", env_id="Toy-v1")
    assert {k: v for k, v in _snapshot(damaged).items() if k != ".lock"} == {
        k: v for k, v in before.items() if k != ".lock"
    }


def test_missing_leaf_is_a_file_not_found_error(small_dataset: Path) -> None:
    _delete_leaf(small_dataset)
    with pytest.raises(FileNotFoundError, match="pixels"):
        ExpertDataset.open(small_dataset)


def test_verify_false_checks_sizes_but_not_checksums(small_dataset: Path) -> None:
    _flip_byte(small_dataset)
    dataset = ExpertDataset.open(small_dataset, verify=False)
    assert len(dataset) == 18
    with pytest.raises(DatasetError, match="checksum mismatch"):
        dataset.validate()
    _truncate(small_dataset)
    with pytest.raises(DatasetError, match="truncated"):
        ExpertDataset.open(small_dataset, verify=False)


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        ExpertDataset.open(tmp_path / "nowhere")
    folder = tmp_path / "plain"
    folder.mkdir()
    TensorDict({"x": torch.zeros(3)}, batch_size=[3]).memmap(folder / "td")
    with pytest.raises(DatasetNotFoundError, match="has no meta.json"):
        ExpertDataset.open(folder)
    # A bare TensorDict.memmap folder has a meta.json, but not a dataset's.
    with pytest.raises(DatasetError, match="is not a dataset"):
        ExpertDataset.open(folder / "td")
    (tmp_path / "file").write_text("x")
    with pytest.raises(DatasetError, match="expected a folder"):
        ExpertDataset.open(tmp_path / "file")


def test_uncommitted_tail_is_ignored_then_cut_by_the_next_writer(small_dataset: Path) -> None:
    # What a writer killed between writing an episode's bytes and committing it leaves behind.
    for file in (small_dataset / "data").rglob("*.memmap"):
        with open(file, "ab") as handle:
            handle.write(b"\xff" * 40)
    (small_dataset / ".meta.json.tmp").write_text('{"half": ')
    before = _snapshot(small_dataset)
    dataset = ExpertDataset.open(small_dataset)
    assert dataset.episodes == [(0, 5), (5, 11), (11, 18)]
    assert torch.equal(dataset.td[11:18]["observation"], synthetic_episode(7, 2)["observation"])
    assert _snapshot(small_dataset) == before
    del dataset
    with ExpertDataset.writer(small_dataset, source="rl_expert", env_id="Toy-v1") as writer:
        writer.add_episode(synthetic_episode(2, seed=50, extras=True))
    dataset = ExpertDataset.open(small_dataset)
    assert dataset.episodes[-1] == (18, 20)
    assert torch.equal(dataset.td[18:20]["pixels"], synthetic_episode(2, 50, extras=True)["pixels"])
    size = (small_dataset / "data" / "observation.memmap").stat().st_size
    assert size == 20 * 4 * 4


def test_a_partial_last_index_record_is_an_uncommitted_episode(small_dataset: Path) -> None:
    # What a writer killed while appending its commit record leaves behind.
    index = small_dataset / "episodes.idx"
    record = index.stat().st_size // 3
    with open(index, "ab") as handle:
        handle.write(b"\x07" * (record // 2))
    before = _snapshot(small_dataset)
    assert ExpertDataset.open(small_dataset).episodes == [(0, 5), (5, 11), (11, 18)]
    assert _snapshot(small_dataset) == before
    with ExpertDataset.writer(small_dataset, source="rl_expert", env_id="Toy-v1") as writer:
        assert writer.num_episodes == 3
        writer.add_episode(synthetic_episode(2, seed=50, extras=True))
    assert index.stat().st_size == 4 * record
    assert ExpertDataset.open(small_dataset).num_episodes == 4
