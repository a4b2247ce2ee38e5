"""Minari interop: ExpertDataset -> Minari -> ExpertDataset gives equal tensors, and torchrl's
MinariExperienceReplay samples the export offline from a local root: with the exported values
through PatchedMinariExperienceReplay, with zeros through torchrl 0.15.0's own class (a test here
fails once torchrl keeps them, so that the patch can be dropped)."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import minari
import numpy as np
import pytest
import torch
from minari.data_collector import EpisodeBuffer
from tensordict import TensorDict
from torchrl.data.datasets.minari_data import MinariExperienceReplay

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.data.minari_format import export_minari, import_minari
from hybrid_torchrl.data.minari_replay import PatchedMinariExperienceReplay

from .conftest import same, stacked_episode


@pytest.fixture
def frame_dataset(tmp_path: Path) -> ExpertDataset:
    """Frame stacks, a compact state with its next twin, teacher Q-values and a truncation."""
    path = tmp_path / "ds"
    with ExpertDataset.writer(
        path,
        source="human_proxy",
        env_id="ALE/Gopher-v5",
        policy_id="proxy-3",
        metadata={"fps": 15},
    ) as writer:
        for index in range(3):
            episode = stacked_episode(6 + index, seed=index, size=8)
            state = torch.randn(7 + index, 5, generator=torch.Generator().manual_seed(index))
            episode["state"], episode["next", "state"] = state[:-1], state[1:]
            episode["teacher_action_value"] = torch.randn(6 + index, 8)
            episode["done"] = torch.zeros(6 + index, 1, dtype=torch.bool)
            if index == 1:
                episode["next", "terminated"][-1] = False
                episode["next", "truncated"][-1] = True
            writer.add_episode(episode)
    return ExpertDataset.open(path)


def test_round_trip_through_minari_gives_equal_tensors(
    frame_dataset: ExpertDataset, tmp_path: Path
) -> None:
    root = tmp_path / "minari"
    folder = export_minari(frame_dataset, "hybrid/gopher-proxy-v0", root=root)
    assert folder == root / "hybrid" / "gopher-proxy-v0"
    stored = json.loads((folder / "data" / "metadata.json").read_text())
    assert stored["total_episodes"] == 3 and stored["total_steps"] == len(frame_dataset)
    assert stored["jpeg_encoding"] is False
    back = import_minari(
        "hybrid/gopher-proxy-v0", tmp_path / "back", source="human_proxy", root=root
    )
    assert (back.source, back.env_id, back.policy_id) == ("human_proxy", "ALE/Gopher-v5", "proxy-3")
    assert back.user_metadata == {"fps": 15}
    assert back.episodes == frame_dataset.episodes
    assert back.episode_returns == frame_dataset.episode_returns
    same(back.td, frame_dataset.td)
    assert set(back.frames) == {("observation",)}
    # Minari's own reader sees T + 1 observations per episode and the step data.
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("MINARI_DATASETS_PATH", str(root))
        loaded = minari.load_dataset("hybrid/gopher-proxy-v0")
        first = next(loaded.iterate_episodes())
    assert first.observations.shape == (7, 4, 8, 8)
    assert np.array_equal(first.actions, frame_dataset.episode(0)["action"].numpy())


def test_import_needs_a_source_that_matches_the_recorded_one(
    frame_dataset: ExpertDataset, tmp_path: Path
) -> None:
    root = tmp_path / "minari"
    export_minari(frame_dataset, "proxy-v1", root=root)
    with pytest.raises(
        ValueError, match="exported with source 'human_proxy'; refusing to import it as 'human'"
    ):
        import_minari("proxy-v1", tmp_path / "x", source="human", root=root)
    with pytest.raises(ValueError, match="source must be one of"):
        import_minari("proxy-v1", tmp_path / "x", source="", root=root)
    assert not (tmp_path / "x").exists()
    with pytest.raises(ValueError, match="already exists"):
        export_minari(frame_dataset, "proxy-v1", root=root)


def test_a_foreign_minari_dataset_imports_with_the_given_source(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    rng = np.random.default_rng(0)
    buffers = [
        EpisodeBuffer(
            observations=rng.standard_normal((5, 3)).astype(np.float32),
            actions=rng.integers(0, 2, 4),
            rewards=np.ones(4),
            terminations=np.array([False, False, False, True]),
            truncations=np.zeros(4, dtype=bool),
            infos={"speed": rng.standard_normal(5)},
        )
    ]
    with pytest.warns(UserWarning):
        minari.create_dataset_from_buffers(
            "foreign-v0",
            buffers,
            observation_space=gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
            action_space=gym.spaces.Discrete(2),
        )
    with pytest.raises(ValueError, match="names no environment"):
        import_minari("foreign-v0", tmp_path / "a", source="agent")
    dataset = import_minari("foreign-v0", tmp_path / "b", source="agent", env_id="Foreign-v0")
    assert dataset.source == "agent" and dataset.user_metadata == {
        "imported_from_minari": "foreign-v0"
    }
    assert torch.equal(dataset.td["observation"], torch.from_numpy(buffers[0].observations[:-1]))
    assert torch.equal(
        dataset.td["next", "observation"], torch.from_numpy(buffers[0].observations[1:])
    )
    assert dataset.td["next", "done"].flatten().tolist() == [False, False, False, True]
    # The collector's infos start with the reset's: step t's info is entry t + 1.
    assert torch.equal(dataset.td["info", "speed"], torch.from_numpy(buffers[0].infos["speed"][1:]))


def test_torchrl_minari_experience_replay_samples_the_export_offline(
    frame_dataset: ExpertDataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "minari"
    export_minari(frame_dataset, "hybrid/gopher-proxy-v0", root=root)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    buffer = MinariExperienceReplay(
        "hybrid/gopher-proxy-v0",
        batch_size=8,
        root=tmp_path / "torchrl",
        download=False,
        load_from_local_minari=True,
    )
    assert len(buffer) == len(frame_dataset)
    batch = buffer.sample()
    assert batch["observation"].shape == (8, 4, 8, 8) and batch["observation"].dtype == torch.uint8
    assert batch["next", "observation"].shape == (8, 4, 8, 8)
    assert batch["action"].shape == (8,) and batch["next", "reward"].shape == (8, 1)
    assert batch["next", "info", "teacher_action_value"].shape == (8, 8)
    assert batch["next", "info", "next.state"].shape == (8, 5)


def _torchrl_view(frame_dataset: ExpertDataset) -> dict[tuple[str, ...], torch.Tensor]:
    """The exported dataset as torchrl's Minari conversion lays it out (TED keys, the infos of
    step t under ("next", "info"), rewards and flags with a trailing 1)."""
    td = frame_dataset.td
    episode = torch.cat(
        [torch.full((end - start,), n) for n, (start, end) in enumerate(frame_dataset.episodes)]
    )
    return {
        ("observation",): td["observation"],
        ("next", "observation"): td["next", "observation"],
        ("action",): td["action"],
        ("next", "reward"): td["next", "reward"],
        ("next", "terminated"): td["next", "terminated"],
        ("next", "truncated"): td["next", "truncated"],
        ("next", "done"): td["next", "terminated"] | td["next", "truncated"],
        ("next", "info", "state"): td["state"],
        ("next", "info", "next.state"): td["next", "state"],
        ("next", "info", "teacher_action_value"): td["teacher_action_value"],
        ("episode",): episode,
    }


def test_patched_minari_experience_replay_holds_the_exported_values(
    frame_dataset: ExpertDataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = tmp_path / "minari"
    export_minari(frame_dataset, "hybrid/values-v0", root=root)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    buffer = PatchedMinariExperienceReplay(
        "hybrid/values-v0",
        batch_size=8,
        root=tmp_path / "torchrl",
        download=False,
        load_from_local_minari=True,
    )
    # The replacement of TensorDict.memmap_like is gone once the conversion is over.
    assert "memmap_like" not in TensorDict.__dict__
    expected = _torchrl_view(frame_dataset)
    # Converted (the memory map written now), then loaded again from torchrl's root by torchrl's
    # own _load (nothing converted, nothing patched): both hold the exported values.
    again = MinariExperienceReplay(
        "hybrid/values-v0", batch_size=8, root=tmp_path / "torchrl", download=False
    )
    for replay in (buffer, again):
        stored = replay[:]
        assert len(replay) == len(frame_dataset)
        for key, value in expected.items():
            assert torch.equal(stored[key].reshape(value.shape).to(value.dtype), value), key
        assert stored["observation"].dtype == torch.uint8
    batch = buffer.sample()
    rows = batch["index"]
    assert torch.equal(batch["observation"], frame_dataset.td["observation"][rows])
    assert torch.equal(batch["next", "observation"], frame_dataset.td["next", "observation"][rows])


def test_patched_minari_experience_replay_only_answers_torchrl_s_call(tmp_path: Path) -> None:
    """memmap_like keeps tensordict's meaning (zeros) for any other folder, even while a
    conversion is running, and its replacement is removed when the conversion fails."""
    buffer = PatchedMinariExperienceReplay.__new__(PatchedMinariExperienceReplay)
    buffer.dataset_id, buffer.root, buffer.split_trajs = "x/y-v0", tmp_path / "torchrl", False
    seen = {}

    def conversion(self: MinariExperienceReplay) -> None:
        filled = TensorDict({"a": torch.arange(1, 4)}, [3])
        seen["elsewhere"] = filled.memmap_like(tmp_path / "elsewhere")["a"].tolist()
        seen["target"] = filled.memmap_like(self.data_path_root)["a"].tolist()
        raise RuntimeError("conversion failed")

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(MinariExperienceReplay, "_download_and_preproc", conversion)
        with pytest.raises(RuntimeError, match="conversion failed"):
            buffer._download_and_preproc()
    assert seen == {"elsewhere": [0, 0, 0], "target": [1, 2, 3]}
    assert "memmap_like" not in TensorDict.__dict__
    assert TensorDict({"a": torch.ones(2)}, [2]).memmap_like(tmp_path / "z")["a"].tolist() == [0, 0]


def test_torchrl_own_minari_experience_replay_still_drops_the_values(
    frame_dataset: ExpertDataset, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """torchrl 0.15.0 stores the converted episodes with TensorDict.memmap_like (a contentless
    copy), for our export and for a dataset Minari wrote itself alike. When this test fails,
    torchrl keeps the values: drop hybrid_torchrl.data.minari_replay and use torchrl's class."""
    root = tmp_path / "minari"
    export_minari(frame_dataset, "hybrid/values-v0", root=root)
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    rng = np.random.default_rng(1)
    plain = [
        EpisodeBuffer(
            observations=rng.standard_normal((6, 3)).astype(np.float32) + 5,
            actions=rng.integers(1, 3, 5),
            rewards=np.ones(5),
            terminations=np.array([False] * 4 + [True]),
            truncations=np.zeros(5, dtype=bool),
        )
        for _ in range(2)
    ]
    with pytest.warns(UserWarning):
        minari.create_dataset_from_buffers(
            "plain-v0",
            plain,
            observation_space=gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
            action_space=gym.spaces.Discrete(3),
        )
    for name, nonzero in (
        ("hybrid/values-v0", frame_dataset.td["observation"]),
        ("plain-v0", torch.from_numpy(plain[0].observations)),
    ):
        assert nonzero.count_nonzero() > 0
        stored = MinariExperienceReplay(
            name,
            batch_size=8,
            root=tmp_path / "torchrl",
            download=False,
            load_from_local_minari=True,
        )[:]
        leaves = [stored.get(key) for key in stored.keys(True, True)]
        assert all(leaf.count_nonzero() == 0 for leaf in leaves), (
            f"torchrl's MinariExperienceReplay now keeps the values of {name}: "
            "hybrid_torchrl.data.minari_replay can go"
        )
