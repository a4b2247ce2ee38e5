"""The checksum algorithm of each dataset: BLAKE3-256 for new datasets, BLAKE2b-256 ones still
read, verified and appended to, digests recomputed by hand from the files' bytes."""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import blake3
import numpy as np
import pytest
import torch
from tensordict import TensorDict

import hybrid_torchrl.data.frames as frames_module
import hybrid_torchrl.data.writer as writer_module
from hybrid_torchrl.data import DatasetError, ExpertDataset
from hybrid_torchrl.data.frames import is_shifted
from hybrid_torchrl.data.index import DIGEST_SIZE, EpisodeIndex, digest, file_bounds, record_dtype
from hybrid_torchrl.data.meta import FRAMES, read_meta
from hybrid_torchrl.data.upgrade import upgrade

from .conftest import same, stacked_episode, write_legacy_dataset

BY_HAND = {
    "blake3-256": lambda data: blake3.blake3(data).digest(),
    "blake2b-256": lambda data: hashlib.blake2b(data, digest_size=32).digest(),
}


def _episodes(count: int = 3) -> list[TensorDict]:
    return [stacked_episode(6 + number, seed=number) for number in range(count)]


def _write(path: Path, episodes: list[TensorDict]) -> Path:
    with ExpertDataset.writer(path, source="rl_expert", env_id="Toy-v1") as writer:
        writer.add_episodes(episodes[:1])
        for episode in episodes[1:]:
            writer.add_episode(episode)
    return path


def _write_blake2b(path: Path, episodes: list[TensorDict], monkeypatch: pytest.MonkeyPatch) -> Path:
    """A dataset as the writer made them before BLAKE3: the same code with the old algorithm."""
    with monkeypatch.context() as patch:
        patch.setattr(writer_module, "CHECKSUM_ALGORITHM", "blake2b-256")
        return _write(path, episodes)


def _check_digests_by_hand(path: Path, algorithm: str) -> int:
    """Recomputes every episode's digest in every file from the raw bytes; returns the count."""
    meta = read_meta(path)
    assert meta["checksum_algorithm"] == algorithm
    index = EpisodeIndex(path, meta)
    records = index.read_all(index.committed(), check=True)
    checked = 0
    slot = 0
    for position, entry in enumerate(meta["files"]):
        frame_slot = None
        if entry["kind"] == FRAMES:
            frame_slot, slot = slot, slot + 1
        ends = file_bounds(entry, records, frame_slot)
        data = (path / entry["file"]).read_bytes()
        for episode, (start, end) in enumerate(zip([0, *ends[:-1]], ends, strict=True)):
            expected = records[episode]["digest"][position].tobytes()
            assert BY_HAND[algorithm](data[start:end]) == expected, (entry["file"], episode)
            checked += 1
    return checked


def _flip(file: Path, offset: int) -> None:
    data = bytearray(file.read_bytes())
    data[offset] ^= 0x01
    file.write_bytes(bytes(data))


def test_a_new_dataset_records_blake3_and_verifies(tmp_path: Path) -> None:
    episodes = _episodes()
    path = _write(tmp_path / "new", episodes)
    assert json.loads((path / "meta.json").read_text())["checksum_algorithm"] == "blake3-256"
    assert _check_digests_by_hand(path, "blake3-256") == 3 * len(read_meta(path)["files"])
    dataset = ExpertDataset.open(path, verify=True)
    dataset.validate()
    for number, episode in enumerate(episodes):
        same(dataset.episode(number), episode)


def test_a_blake2b_dataset_opens_verifies_and_appends_with_blake2b(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    episodes = _episodes(4)
    path = _write_blake2b(tmp_path / "old", episodes[:3], monkeypatch)
    _check_digests_by_hand(path, "blake2b-256")
    ExpertDataset.open(path, verify=True).validate()
    # Appending keeps the dataset's algorithm: every record of a dataset uses the same one.
    with ExpertDataset.writer(path, source="rl_expert", env_id="Toy-v1") as writer:
        writer.add_episode(episodes[3])
    assert _check_digests_by_hand(path, "blake2b-256") == 4 * len(read_meta(path)["files"])
    dataset = ExpertDataset.open(path, verify=True)
    for number, episode in enumerate(episodes):
        same(dataset.episode(number), episode)


@pytest.mark.parametrize("algorithm", ["blake3-256", "blake2b-256"])
@pytest.mark.parametrize(
    ("file", "episode"),
    [("data/observation.frames", 1), ("data/next/reward.memmap", 2), ("data/action.memmap", 0)],
)
def test_a_flipped_byte_is_found_whatever_the_algorithm(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, algorithm: str, file: str, episode: int
) -> None:
    episodes = _episodes()
    if algorithm == "blake2b-256":
        path = _write_blake2b(tmp_path / "d", episodes, monkeypatch)
    else:
        path = _write(tmp_path / "d", episodes)
    meta = read_meta(path)
    index = EpisodeIndex(path, meta)
    records = index.read_all(index.committed(), check=True)
    position = [entry["file"] for entry in meta["files"]].index(file)
    entry = meta["files"][position]
    frame_slot = 0 if entry["kind"] == FRAMES else None
    ends = file_bounds(entry, records, frame_slot)
    start = 0 if episode == 0 else int(ends[episode - 1])
    _flip(path / file, (start + int(ends[episode])) // 2)
    opened = ExpertDataset.open(path, verify=False)  # sizes are right: only hashing finds it
    message = f"checksum mismatch in {file!r} for episode {episode}"
    with pytest.raises(DatasetError, match=message):
        ExpertDataset.open(path, verify=True)
    with pytest.raises(DatasetError, match=message):
        opened.validate()


@pytest.mark.parametrize("algorithm", ["md5", "blake3-512", None])
def test_an_unknown_algorithm_is_refused_naming_it(tmp_path: Path, algorithm: str | None) -> None:
    path = _write(tmp_path / "d", _episodes(1))
    meta = json.loads((path / "meta.json").read_text())
    meta["checksum_algorithm"] = algorithm
    (path / "meta.json").write_text(json.dumps(meta))
    before = {file: file.read_bytes() for file in path.rglob("*") if file.is_file()}
    message = f"unknown checksum_algorithm {algorithm!r}"
    for verify in (True, False):
        with pytest.raises(DatasetError, match=message):
            ExpertDataset.open(path, verify=verify)
    with pytest.raises(DatasetError, match=message):
        ExpertDataset.writer(path, source="rl_expert", env_id="Toy-v1")
    after = {file: file.read_bytes() for file in path.rglob("*") if file.is_file()}
    assert {k: v for k, v in after.items() if k.name != ".lock"} == {
        k: v for k, v in before.items() if k.name != ".lock"
    }


def test_an_upgraded_schema_1_dataset_gets_blake3(tmp_path: Path) -> None:
    episodes = _episodes()
    path = write_legacy_dataset(tmp_path / "legacy", episodes)
    upgrade(path)
    _check_digests_by_hand(path, "blake3-256")
    dataset = ExpertDataset.open(path, verify=True)
    for number, episode in enumerate(episodes):
        same(dataset.episode(number), episode)


@pytest.fixture(params=["memcmp", "numpy"])
def comparison(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> str:
    """Runs a test with is_shifted's memcmp comparison, then with its numpy fallback."""
    if request.param == "memcmp":
        if sys.platform.startswith("linux"):
            assert frames_module._MEMCMP is not None
        elif frames_module._MEMCMP is None:
            pytest.skip("no C library memcmp here")
    else:
        monkeypatch.setattr(frames_module, "_MEMCMP", None)
    return request.param


@pytest.mark.usefixtures("comparison")
@pytest.mark.parametrize(
    ("dtype", "frame"),
    [
        (torch.uint8, (5, 3)),  # 15 bytes a frame: the numpy fallback compares bytes
        (torch.uint8, (3, 2)),  # 6: it compares 2-byte words
        (torch.int16, (2, 1)),  # 4: 4-byte words
        (torch.float32, (2, 3)),  # 24: 8-byte words
    ],
)
def test_is_shifted_finds_any_changed_byte_whatever_the_word_size(
    dtype: torch.dtype, frame: tuple[int, ...]
) -> None:
    length, stack = 7, 3
    generator = torch.Generator().manual_seed(0)
    raw = torch.randint(
        0, 256, (length + stack, *frame, dtype.itemsize), dtype=torch.uint8, generator=generator
    )
    frames = raw.view(dtype).reshape(length + stack, *frame)
    stacks = torch.stack([frames[t : t + stack] for t in range(length + 1)])
    now, then = stacks[:-1].clone(), stacks[1:].clone()
    assert is_shifted(now, then)
    size = now.numel() * dtype.itemsize
    frame_bytes = size // (length * stack)
    for offset in range(0, size, max(1, size // 50)):
        for side in (0, 1):
            pair = [now.clone(), then.clone()]
            pair[side].view(torch.uint8).reshape(-1)[offset] ^= 0x80
            # The oldest frame of the first stack and the newest of the last next stack are
            # in one stack only: changing them keeps the pattern.
            alone = offset < frame_bytes if side == 0 else offset >= size - frame_bytes
            assert is_shifted(*pair) == alone, (offset, side)


@pytest.mark.usefixtures("comparison")
def test_is_shifted_compares_bits_not_values() -> None:
    # -0.0 == 0.0 as floats, not as bytes: frames must be stored exactly.
    following = torch.zeros(4, 2, 3, 1)
    following[1, 0, 0, 0] = -0.0
    assert not is_shifted(torch.zeros(4, 2, 3, 1), following)
    assert is_shifted(torch.zeros(4, 2, 3, 1), torch.zeros(4, 2, 3, 1))


def test_both_algorithms_fill_the_same_record_layout() -> None:
    # 32 bytes per file and episode whatever the algorithm: schema 2's layout did not change.
    data = np.arange(1000, dtype=np.uint16).view(np.uint8)
    assert len(digest(data, "blake3-256")) == len(digest(data, "blake2b-256")) == DIGEST_SIZE
    assert digest(data, "blake3-256") == blake3.blake3(data.tobytes()).digest()
    assert digest(data, "blake2b-256") == hashlib.blake2b(data.tobytes(), digest_size=32).digest()
    assert record_dtype(3, 1)["digest"].shape == (3, DIGEST_SIZE)


@pytest.mark.usefixtures("comparison")
def test_is_shifted_checks_across_its_blocks() -> None:
    # 256 KiB stacks: blocks of 4 steps, so steps 3 and 4 are compared across a block's end.
    episode = stacked_episode(10, seed=0, size=256)
    now, then = episode["observation"], episode["next", "observation"]
    assert is_shifted(now, then)
    for step in range(10):
        for frame in range(4):
            for side in (0, 1):
                pair = [now.clone(), then.clone()]
                pair[side][step, frame, 100, 100] ^= 0x01
                alone = (side, step, frame) in {(0, 0, 0), (1, 9, 3)}
                assert is_shifted(*pair) == alone, (side, step, frame)
