"""ExpertDataset: round trip, append, writer validation, splits and replay buffers."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from tensordict import MemoryMappedTensor, TensorDict
from torchrl.data import SliceSampler

from hybrid_torchrl.data import (
    DatasetError,
    DatasetView,
    ExpertDataset,
    IndexSampler,
    IndexSamplerWithoutReplacement,
)

from .conftest import synthetic_episode


def _leaf_sizes(path: Path) -> dict[str, int]:
    return {str(p.relative_to(path)): p.stat().st_size for p in (path / "data").rglob("*.memmap")}


def test_round_trip_keeps_tensors_episodes_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    written = [synthetic_episode(4 + i, seed=10 + i, extras=True) for i in range(3)]
    with ExpertDataset.writer(
        path, source="human", env_id="ALE/Gopher-v5", policy_id="player-1", metadata={"fps": 15}
    ) as writer:
        assert [writer.add_episode(episode) for episode in written] == [0, 1, 2]
        assert writer.num_transitions == 4 + 5 + 6

    dataset = ExpertDataset.open(path)
    assert len(dataset) == 15 and dataset.num_episodes == 3
    assert dataset.episodes == [(0, 4), (4, 9), (9, 15)]
    assert dataset.source == "human" and dataset.env_id == "ALE/Gopher-v5"
    assert dataset.env_version == "v5" and dataset.policy_id == "player-1"
    assert dataset.user_metadata == {"fps": 15}
    meta = dataset.metadata
    assert meta["schema_version"] == 2 and meta["num_transitions"] == 15
    assert meta["checksum_algorithm"] == "blake3-256"
    assert meta["observation_spec"]["observation"] == {"dtype": "float32", "shape": [4]}
    assert meta["action_spec"] == {"action": {"dtype": "int64", "shape": []}}
    assert dataset.specs["pixels"] == (torch.uint8, (2, 5, 5))
    for episode, (start, end), ret in zip(
        written, dataset.episodes, dataset.episode_returns, strict=True
    ):
        stored = dataset.td[start:end]
        assert set(stored.keys(True, True)) == set(episode.keys(True, True))
        for key in episode.keys(True, True):
            assert stored[key].dtype == episode[key].dtype
            assert torch.equal(stored[key], episode[key]), key
        assert ret == pytest.approx(float(episode["next", "reward"].double().sum()), abs=1e-9)
    assert torch.equal(dataset.episode(-1)["pixels"], written[2]["pixels"])
    # The metadata is a copy: changing it changes nothing in the dataset.
    meta["source"] = "human_proxy"
    assert dataset.source == "human"


def test_open_maps_files_read_only_without_copying(small_dataset: Path) -> None:
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in small_dataset.rglob("*.memmap")}
    dataset = ExpertDataset.open(small_dataset)
    leaf = dataset.td["next", "observation"]
    assert isinstance(leaf, MemoryMappedTensor)
    assert Path(leaf.filename) == small_dataset / "data" / "next" / "observation.memmap"
    maps = Path("/proc/self/maps").read_text()
    assert str(small_dataset / "data" / "pixels.memmap") in maps
    # Copy-on-write: an in-place change stays in this process.
    leaf[0, 0] = 1234.0
    after = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in small_dataset.rglob("*.memmap")}
    assert after == before
    assert dataset.td.is_locked
    with pytest.raises(RuntimeError):
        dataset.td["new_key"] = torch.zeros(len(dataset))


def test_reopening_the_writer_appends(small_dataset: Path) -> None:
    with ExpertDataset.writer(
        small_dataset, source="rl_expert", env_id="Toy-v1", metadata={"session": 2}
    ) as writer:
        assert writer.num_episodes == 3
        assert writer.add_episode(synthetic_episode(9, seed=99, extras=True)) == 3
    dataset = ExpertDataset.open(small_dataset)
    assert dataset.episodes[-1] == (18, 27) and len(dataset) == 27
    assert dataset.policy_id == "dqn-7"  # kept when the second session did not name one
    assert dataset.user_metadata == {"session": 2}
    assert torch.equal(dataset.td[18:27]["pixels"], synthetic_episode(9, 99, extras=True)["pixels"])
    assert torch.equal(dataset.td[0:5]["action"], synthetic_episode(5, 0, extras=True)["action"])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"source": "human"}, "source='rl_expert'"),
        ({"env_id": "Other-v0"}, "env_id='Toy-v1'"),
        ({"policy_id": "someone-else"}, "policy_id='dqn-7'"),
    ],
)
def test_append_refuses_another_source_env_or_policy(
    small_dataset: Path, change: dict[str, str], message: str
) -> None:
    arguments = {"source": "rl_expert", "env_id": "Toy-v1", **change}
    with pytest.raises(ValueError, match=message):
        ExpertDataset.writer(small_dataset, **arguments)


def test_append_requires_the_same_keys_dtypes_and_shapes(small_dataset: Path) -> None:
    sizes = _leaf_sizes(small_dataset)
    meta = (small_dataset / "meta.json").read_bytes()
    index = (small_dataset / "episodes.idx").read_bytes()
    with ExpertDataset.writer(small_dataset, source="rl_expert", env_id="Toy-v1") as writer:
        with pytest.raises(ValueError, match=r"missing \['pixels', 'teacher_action_value'\]"):
            writer.add_episode(synthetic_episode(5, seed=1))
        episode = synthetic_episode(5, seed=1, extras=True)
        episode["action"] = episode["action"].to(torch.int32)
        with pytest.raises(ValueError, match="leaf action has dtype int32"):
            writer.add_episode(episode)
        episode = synthetic_episode(5, seed=1, extras=True)
        episode["teacher_action_value"] = torch.zeros(5, 4)
        with pytest.raises(ValueError, match=r"step shape \[4\].*step shape \[3\]"):
            writer.add_episode(episode)
    # Rejected episodes write nothing.
    assert _leaf_sizes(small_dataset) == sizes
    assert (small_dataset / "meta.json").read_bytes() == meta
    assert (small_dataset / "episodes.idx").read_bytes() == index


def test_append_refuses_conflicting_metadata(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    ExpertDataset.writer(path, source="human", env_id="Apple-v0", metadata={"player": "a"}).close()
    with pytest.raises(ValueError, match="player='a', got 'b'"):
        ExpertDataset.writer(path, source="human", env_id="Apple-v0", metadata={"player": "b"})


@pytest.mark.parametrize("source", ["human-proxy", "Human", "", None, "expert"])
def test_bad_source_is_named(tmp_path: Path, source: object) -> None:
    with pytest.raises(ValueError, match=f"got {source!r}"):
        ExpertDataset.writer(tmp_path / "ds", source=source, env_id="Toy-v1")  # type: ignore[arg-type]
    assert not (tmp_path / "ds").exists()


def test_writer_rejects_bad_episodes(tmp_path: Path) -> None:
    with ExpertDataset.writer(tmp_path / "ds", source="rl_expert", env_id="Toy-v1") as writer:
        with pytest.raises(ValueError, match="empty episode"):
            writer.add_episode(synthetic_episode(3, seed=0)[:0])
        with pytest.raises(ValueError, match=r"batch size \[T\], got \[2, 3\]"):
            writer.add_episode(torch.stack([synthetic_episode(3, 0), synthetic_episode(3, 1)]))
        with pytest.raises(ValueError, match="lacks the transition keys \\['next.truncated'\\]"):
            writer.add_episode(synthetic_episode(3, seed=0).exclude(("next", "truncated")))
        unfinished = synthetic_episode(3, seed=0)
        unfinished["next", "done"][-1] = False
        with pytest.raises(ValueError, match="last step of an episode must be done"):
            writer.add_episode(unfinished)
        two = synthetic_episode(4, seed=0)
        two["next", "done"][1] = True
        with pytest.raises(ValueError, match="step 1 of 4 is done"):
            writer.add_episode(two)
        bad_reward = synthetic_episode(3, seed=0)
        bad_reward["next", "reward"][0] = float("nan")
        with pytest.raises(ValueError, match="not finite"):
            writer.add_episode(bad_reward)
        with pytest.raises(ValueError, match="must be a TensorDict"):
            writer.add_episode({"observation": torch.zeros(3)})  # type: ignore[arg-type]
        assert writer.num_episodes == 0
    assert len(ExpertDataset.open(tmp_path / "ds")) == 0


def test_writer_refuses_foreign_folders_metadata_and_a_second_writer(tmp_path: Path) -> None:
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "todo.txt").write_text("keep me")
    with pytest.raises(ValueError, match="not empty and not a dataset"):
        ExpertDataset.writer(tmp_path / "notes", source="human", env_id="Apple-v0")
    assert os.listdir(tmp_path / "notes") == ["todo.txt"]
    with pytest.raises(ValueError, match="metadata must be plain JSON"):
        ExpertDataset.writer(
            tmp_path / "ds", source="human", env_id="Apple-v0", metadata={"t": torch.zeros(1)}
        )
    with (
        ExpertDataset.writer(tmp_path / "ds2", source="human", env_id="Apple-v0"),
        pytest.raises(ValueError, match="being written by another process"),
    ):
        ExpertDataset.writer(tmp_path / "ds2", source="human", env_id="Apple-v0")
    # Released on close.
    ExpertDataset.writer(tmp_path / "ds2", source="human", env_id="Apple-v0").close()


@pytest.fixture(scope="module")
def paper_sized(tmp_path_factory: pytest.TempPathFactory) -> ExpertDataset:
    """16,000 transitions in 16 episodes, as collected per expert in the paper."""
    path = tmp_path_factory.mktemp("paper") / "ds"
    with ExpertDataset.writer(path, source="human_proxy", env_id="AppleGame-v0") as writer:
        for index in range(16):
            writer.add_episode(synthetic_episode(1000, seed=index))
    return ExpertDataset.open(path)


def test_split_matches_the_paper_sizes(paper_sized: ExpertDataset) -> None:
    train, test = paper_sized.split(test_size=1_500, seed=3)
    assert isinstance(train, DatasetView) and (len(train), len(test)) == (14_500, 1_500)
    combined = torch.cat([train.indices, test.indices])
    assert torch.equal(combined.sort().values, torch.arange(16_000))
    assert not set(train.indices.tolist()) & set(test.indices.tolist())
    # Random, not the last 1,500.
    assert test.indices.max() - test.indices.min() > 10_000
    again_train, again_test = paper_sized.split(test_size=0.09375, seed=3)
    assert torch.equal(again_test.indices, test.indices)
    assert torch.equal(again_train.indices, train.indices)
    _, other = paper_sized.split(test_size=1_500, seed=4)
    assert not torch.equal(other.indices, test.indices)
    assert torch.equal(test[0:3]["observation"], paper_sized.td[test.indices[:3]]["observation"])
    small_train, small_test = paper_sized.split(test_size=100, train_size=200, seed=0)
    assert (len(small_train), len(small_test)) == (200, 100)


@pytest.mark.parametrize(
    "sizes",
    [
        {"test_size": 0},
        {"test_size": 16_000},
        {"test_size": 1.0},
        {"test_size": -1},
        {"test_size": True},
        {"test_size": "10"},
        {"test_size": 10, "train_size": 15_991},
    ],
)
def test_split_rejects_bad_sizes(paper_sized: ExpertDataset, sizes: dict[str, object]) -> None:
    with pytest.raises(ValueError, match="size"):
        paper_sized.split(**sizes)  # type: ignore[arg-type]


def test_replay_buffer_samples_the_stored_rows(paper_sized: ExpertDataset) -> None:
    buffer = paper_sized.replay_buffer(64, generator=torch.Generator().manual_seed(0))
    assert len(buffer) == 16_000
    stored = buffer.storage[:]
    # The storage is the memory-mapped dataset itself, not a copy.
    assert isinstance(stored["next", "observation"], MemoryMappedTensor)
    assert (
        stored["observation"].untyped_storage().data_ptr()
        == paper_sized.td["observation"].untyped_storage().data_ptr()
    )
    batch = buffer.sample()
    assert batch.batch_size == torch.Size([64])
    assert batch["observation"].shape == (64, 4) and batch["action"].shape == (64,)
    rows = paper_sized.td[batch["index"]]
    for key in rows.keys(True, True):
        assert torch.equal(batch[key], rows[key]), key
    with pytest.raises(RuntimeError):
        buffer.extend(batch)
    prefetching = paper_sized.replay_buffer(16, prefetch=2)
    for _ in range(3):
        batch = prefetching.sample()
        assert torch.equal(batch["action"], paper_sized.td["action"][batch["index"]])


def test_train_buffer_samples_only_training_rows(paper_sized: ExpertDataset) -> None:
    train, test = paper_sized.split(test_size=1_500, seed=0)
    train_rows = set(train.indices.tolist())
    buffer = train.replay_buffer(512)
    for _ in range(5):
        batch = buffer.sample()
        assert set(batch["index"].tolist()) <= train_rows
        assert torch.equal(batch["observation"], paper_sized.td["observation"][batch["index"]])
    # Without replacement, one pass over the buffer is one epoch of the training rows.
    epoch = train.replay_buffer(1_000, replacement=False)
    seen = torch.cat([batch["index"] for batch in epoch])
    assert seen.numel() == 14_500
    assert torch.equal(seen.sort().values, train.indices)
    test_batch = test.replay_buffer(32).sample()
    assert set(test_batch["index"].tolist()) <= set(test.indices.tolist())


def test_replay_buffer_accepts_torchrl_samplers(paper_sized: ExpertDataset) -> None:
    buffer = paper_sized.replay_buffer(
        50, sampler=SliceSampler(slice_len=10, end_key=("next", "done"))
    )
    batch = buffer.sample()
    episode_of = torch.arange(16_000) // 1_000
    # SliceSampler writes the index with a trailing storage-dimension axis.
    for row in batch["index"].reshape(5, 10):
        assert episode_of[row].unique().numel() == 1
        assert torch.equal(row, torch.arange(int(row[0]), int(row[0]) + 10))
    with pytest.raises(ValueError, match="either sampler or indices"):
        paper_sized.replay_buffer(8, sampler=SliceSampler(slice_len=2), indices=[1, 2])
    with pytest.raises(ValueError, match="out of range"):
        paper_sized.replay_buffer(8, indices=[0, 16_000])
    with pytest.raises(ValueError, match="batch_size"):
        paper_sized.replay_buffer(0)


def test_index_sampler_state_round_trip(tmp_path: Path) -> None:
    # torchrl's convention: replacement=False makes the without-replacement variant.
    sampler = IndexSampler([5, 6, 7, 8], replacement=False)
    assert isinstance(sampler, IndexSamplerWithoutReplacement)
    data = TensorDict({"x": torch.arange(10)}, batch_size=[10])
    from torchrl.data import TensorDictReplayBuffer, TensorStorage

    buffer = TensorDictReplayBuffer(storage=TensorStorage(data), sampler=sampler, batch_size=3)
    first = buffer.sample()["x"]
    sampler.dumps(tmp_path / "state")
    restored = IndexSamplerWithoutReplacement([0])
    restored.loads(tmp_path / "state")
    assert torch.equal(restored.indices, torch.tensor([5, 6, 7, 8]))
    assert torch.equal(restored._order, sampler._order)
    rest = buffer.sample()["x"]
    assert sorted(first.tolist() + rest.tolist()) == [5, 6, 7, 8]
    assert sampler.ran_out
    with pytest.raises(ValueError, match="non-empty"):
        IndexSampler([])
    with pytest.raises(ValueError, match="integers"):
        IndexSampler(torch.tensor([0.5]))
    assert json.loads((tmp_path / "state" / "index_sampler.json").read_text())["indices"] == [
        5,
        6,
        7,
        8,
    ]


def test_a_commit_appends_one_index_record_and_leaves_meta_json_alone(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    with ExpertDataset.writer(path, source="rl_expert", env_id="Toy-v1") as writer:
        writer.add_episode(synthetic_episode(3, seed=0))
        meta = (path / "meta.json").read_bytes()
        record = (path / "episodes.idx").stat().st_size
        sizes = _leaf_sizes(path)
        for index in range(1, 30):
            writer.add_episode(synthetic_episode(3, seed=index))
            # Flat append cost: the same bytes written per episode, whatever came before.
            assert (path / "episodes.idx").stat().st_size == (index + 1) * record
            assert _leaf_sizes(path) == {name: (index + 1) * size for name, size in sizes.items()}
            assert (path / "meta.json").read_bytes() == meta
    assert "episodes" not in json.loads(meta)
    dataset = ExpertDataset.open(path)
    assert dataset.num_episodes == 30 and dataset.episode_lengths == [3] * 30


def test_add_episodes_commits_a_batch(tmp_path: Path) -> None:
    episodes = [synthetic_episode(2 + i % 3, seed=i, extras=True) for i in range(7)]
    with ExpertDataset.writer(tmp_path / "ds", source="rl_expert", env_id="Toy-v1") as writer:
        assert writer.add_episodes(episodes[:4]) == [0, 1, 2, 3]
        assert writer.add_episodes([]) == []
        bad = synthetic_episode(3, seed=9)
        with pytest.raises(ValueError, match="episode 1 of 2: .*missing"):
            writer.add_episodes([episodes[4], bad])
        assert writer.add_episodes(episodes[4:]) == [4, 5, 6]
    dataset = ExpertDataset.open(tmp_path / "ds")
    for index, episode in enumerate(episodes):
        for key in episode.keys(True, True):
            assert torch.equal(dataset.episode(index)[key], episode[key])
    assert dataset.episode_returns == pytest.approx(
        [float(e["next", "reward"].double().sum()) for e in episodes]
    )


def test_open_without_verify_reads_only_the_last_index_record(small_dataset: Path) -> None:
    index = small_dataset / "episodes.idx"
    data = bytearray(index.read_bytes())
    record = len(data) // 3
    data[record + 9] ^= 0x10  # the return of episode 1
    index.write_bytes(bytes(data))
    dataset = ExpertDataset.open(small_dataset, verify=False)
    assert len(dataset) == 18
    with pytest.raises(DatasetError, match="record 1 of 'episodes.idx' is bad"):
        dataset.validate()
    with pytest.raises(DatasetError, match="record 1 of 'episodes.idx' is bad"):
        ExpertDataset.open(small_dataset)
