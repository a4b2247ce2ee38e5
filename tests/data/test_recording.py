"""Cutting collector batches into episodes and recording torchrl rollouts."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, SerialEnv

from hybrid_torchrl.data import EpisodeRecorder, ExpertDataset, record_episodes, split_episodes

from .conftest import synthetic_episode


def _unfinished(length: int, seed: int) -> TensorDict:
    piece = synthetic_episode(length, seed)
    piece["next", "done"][-1] = False
    piece["next", "terminated"][-1] = False
    return piece


def _stream(lengths: list[int], tail: int, seed: int) -> tuple[TensorDict, list[TensorDict]]:
    """Episodes of ``lengths`` back to back, then ``tail`` steps of an unfinished one."""
    episodes = [synthetic_episode(length, seed + i) for i, length in enumerate(lengths)]
    pieces = episodes + ([_unfinished(tail, seed + 100)] if tail else [])
    return torch.cat(pieces, 0), episodes


def _assert_same(actual: TensorDictBase, expected: TensorDictBase) -> None:
    assert actual.batch_size == expected.batch_size
    assert set(actual.keys(True, True)) == set(expected.keys(True, True))
    for key in expected.keys(True, True):
        assert torch.equal(actual[key], expected[key]), key


def test_split_episodes_single_env() -> None:
    stream, episodes = _stream([3, 4, 2], tail=2, seed=0)
    finished, tails = split_episodes(stream)
    assert len(finished) == 3
    for actual, expected in zip(finished, episodes, strict=True):
        _assert_same(actual, expected)
    assert len(tails) == 1 and tails[0].batch_size == torch.Size([2])
    _assert_same(tails[0], _unfinished(2, 100))


def test_split_episodes_batched_orders_by_finish_step() -> None:
    first, first_episodes = _stream([5, 3], tail=0, seed=0)  # ends at steps 4 and 7
    second, second_episodes = _stream([2, 4], tail=2, seed=10)  # ends at steps 1 and 5
    finished, tails = split_episodes(torch.stack([first, second]))
    expected = [second_episodes[0], first_episodes[0], second_episodes[1], first_episodes[1]]
    for actual, wanted in zip(finished, expected, strict=True):
        _assert_same(actual, wanted)
    assert [tail.batch_size[0] for tail in tails] == [0, 2]
    with pytest.raises(ValueError, match=r"\[T\] or \[N, T\]"):
        split_episodes(torch.stack([first.unsqueeze(0)]))
    with pytest.raises(ValueError, match="no done key next.done"):
        split_episodes(first.exclude(("next", "done")))


def test_split_episodes_drops_abandoned_trajectories() -> None:
    stream, episodes = _stream([3, 3], tail=0, seed=0)
    abandoned = _unfinished(2, seed=7)
    stream = torch.cat([abandoned, stream], 0)
    # As a collector with reset_at_each_iter=True numbers them: a new id without done.
    stream["collector", "traj_ids"] = torch.tensor([0, 0, 1, 1, 1, 2, 2, 2])
    finished, tails = split_episodes(stream)
    assert len(finished) == 2
    for actual, expected in zip(finished, episodes, strict=True):
        _assert_same(actual.exclude("collector"), expected)
    assert tails[0].batch_size[0] == 0


def test_recorder_joins_episodes_across_reused_batches(tmp_path: Path) -> None:
    stream, episodes = _stream([4, 7, 1, 3], tail=3, seed=0)  # 18 steps
    # A DQN teacher's Q-values, stored under the name the distillation loss reads.
    stream["action_value"] = torch.randn(18, 3, generator=torch.Generator().manual_seed(5))
    bounds = [(0, 4), (4, 11), (11, 12), (12, 15)]
    # A collector hands out the same buffer every time: fill it in place.
    buffer = stream[:6].clone()
    buffer["collector", "traj_ids"] = torch.zeros(6, dtype=torch.long)
    with ExpertDataset.writer(tmp_path / "ds", source="rl_expert", env_id="Toy-v1") as writer:
        recorder = EpisodeRecorder(writer, rename_keys={"action_value": "teacher_action_value"})
        written = []
        for start in range(0, 18, 6):
            buffer.update_(stream[start : start + 6])
            written.append(recorder.extend(buffer))
        assert written == [1, 2, 1]  # episodes end at steps 3, 10, 11 and 14
        assert recorder.pending_transitions == 3
        assert recorder.discard_pending() == 3 and recorder.dropped_transitions == 3
    dataset = ExpertDataset.open(tmp_path / "ds")
    assert dataset.episodes == bounds
    assert "collector" not in dataset.td.keys()
    for index, (expected, (start, end)) in enumerate(zip(episodes, bounds, strict=True)):
        expected = expected.clone()
        expected["teacher_action_value"] = stream["action_value"][start:end]
        _assert_same(dataset.episode(index), expected)


def test_recorder_stops_at_max_episodes_and_checks_batches(tmp_path: Path) -> None:
    stream, _ = _stream([2, 2, 2, 2], tail=0, seed=0)
    with ExpertDataset.writer(tmp_path / "ds", source="rl_expert", env_id="Toy-v1") as writer:
        recorder = EpisodeRecorder(writer, max_episodes=3)
        assert recorder.extend(stream) == 3 and recorder.full
        assert recorder.extend(stream) == 0
        with pytest.raises(ValueError, match="holds 2 envs, earlier batches held 1"):
            recorder.extend(torch.stack([stream, stream]))
        with pytest.raises(ValueError, match="rename_keys names pixels"):
            EpisodeRecorder(writer, rename_keys={"pixels": "x"}).extend(stream)
    assert ExpertDataset.open(tmp_path / "ds").num_episodes == 3
    with pytest.raises(ValueError, match="max_episodes"):
        EpisodeRecorder(writer, max_episodes=0)


def _check_rollout_episodes(dataset: ExpertDataset) -> None:
    """Episodes of a real env: chained observations, done only at the end."""
    for start, end in dataset.episodes:
        episode = dataset.td[start:end]
        assert torch.equal(episode["observation"][1:], episode["next", "observation"][:-1])
        done = episode["next", "done"].flatten()
        assert bool(done[-1]) and not bool(done[:-1].any())
    assert all(episode_return > 0 for episode_return in dataset.episode_returns)


def test_record_episodes_with_a_torchrl_collector(tmp_path: Path) -> None:
    dataset = record_episodes(
        GymEnv("CartPole-v1"),
        None,
        tmp_path / "cartpole",
        episodes=3,
        source="rl_expert",
        env_id="CartPole-v1",
        policy_id="random",
        frames_per_batch=16,
    )
    assert dataset.num_episodes == 3 and dataset.policy_id == "random"
    assert dataset.episode_returns == [float(n) for n in dataset.episode_lengths]  # +1 per step
    assert "collector" not in dataset.td.keys()
    assert dataset.specs["action"] == (torch.int64, (2,))
    _check_rollout_episodes(dataset)


def test_recorder_with_a_batched_env_and_collector(tmp_path: Path) -> None:
    env = SerialEnv(2, lambda: GymEnv("CartPole-v1"))
    env.set_seed(0)
    collector = Collector(env, None, frames_per_batch=20, total_frames=400)
    with ExpertDataset.writer(tmp_path / "ds", source="rl_expert", env_id="CartPole-v1") as writer:
        recorder = EpisodeRecorder(writer)
        for batch in collector:
            assert batch.batch_size == torch.Size([2, 10])
            recorder.extend(batch)
        collector.shutdown()
    dataset = ExpertDataset.open(tmp_path / "ds")
    assert dataset.num_episodes == recorder.episodes_written >= 4
    assert len(dataset) + recorder.pending_transitions + recorder.dropped_transitions == 400
    _check_rollout_episodes(dataset)


def test_record_episodes_warns_when_max_frames_runs_out(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match="of 1000 episodes within max_frames=32"):
        dataset = record_episodes(
            GymEnv("CartPole-v1"),
            None,
            tmp_path / "short",
            episodes=1000,
            source="rl_expert",
            env_id="CartPole-v1",
            frames_per_batch=16,
            max_frames=32,
        )
    assert len(dataset) <= 32 and dataset.num_episodes < 1000
    with pytest.raises(ValueError, match="episodes must be a positive int"):
        record_episodes(
            GymEnv("CartPole-v1"),
            None,
            tmp_path / "x",
            episodes=0,
            source="rl_expert",
            env_id="CartPole-v1",
        )
