"""Frame-stacked observations stored once: exact rebuilding, on Gopher data and on odd data."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import SliceSampler, TensorDictReplayBuffer, TensorStorage

from hybrid_torchrl.data import ExpertDataset, FrameStackTransform, split_episodes
from hybrid_torchrl.data import writer as writer_module
from hybrid_torchrl.data.frames import encode_stacks, rebuild_stacks
from hybrid_torchrl.envs.atari import GOPHER_ENV_ID, make_gopher_env

from .conftest import same, stacked_episode, write_legacy_dataset


def _disk(path: Path) -> int:
    return sum(file.stat().st_size for file in path.rglob("*") if file.is_file())


@pytest.fixture(scope="module")
def gopher_episodes() -> list[TensorDict]:
    """Five short Gopher episodes of random play with the paper's preprocessing and the compact
    state, as the chain records them."""
    env = make_gopher_env(1, seed=0, max_episode_steps=40, compact_state=True)
    collector = Collector(env, None, frames_per_batch=64, total_frames=256)
    episodes: list[TensorDict] = []
    for batch in collector:
        finished, _ = split_episodes(batch)
        episodes += [episode.exclude("collector").clone() for episode in finished]
    collector.shutdown()
    assert len(episodes) >= 5
    return episodes[:5]


@pytest.fixture(scope="module")
def gopher_pair(
    gopher_episodes: list[TensorDict], tmp_path_factory: pytest.TempPathFactory
) -> tuple[ExpertDataset, ExpertDataset]:
    """The same Gopher episodes in today's format (schema 2, frames once) and the schema 1
    format (whole stacks)."""
    root = tmp_path_factory.mktemp("gopher")
    with ExpertDataset.writer(root / "new", source="rl_expert", env_id=GOPHER_ENV_ID) as writer:
        for episode in gopher_episodes:
            writer.add_episode(episode)
    write_legacy_dataset(root / "old", gopher_episodes, env_id=GOPHER_ENV_ID)
    return ExpertDataset.open(root / "new"), ExpertDataset.open(root / "old")


def test_gopher_frames_are_stored_once_and_read_back_exactly(
    gopher_episodes: list[TensorDict], gopher_pair: tuple[ExpertDataset, ExpertDataset]
) -> None:
    new, old = gopher_pair
    assert [tuple(f["key"]) for f in new.metadata["files"] if f["kind"] == "frames"] == [
        ("observation",)
    ]
    assert new.specs == old.specs
    assert new.specs["observation"] == (torch.uint8, (4, 84, 84))
    same(new.td, old.td)
    for index, episode in enumerate(gopher_episodes):
        same(new.episode(index), episode)
    rows = torch.tensor([0, 3, 41, len(new) - 1, 7])
    same(new[rows], old.td[rows])
    same(new[5], old.td[5])
    # K + T frames per episode: each frame once, plus the zeros before the first.
    frames = new.frames[("observation",)][0]
    assert frames.shape[0] == len(new) + 4 * new.num_episodes
    assert _disk(new.path) * 6 <= _disk(old.path)


def test_sampled_gopher_batches_equal_the_whole_stack_format(
    gopher_pair: tuple[ExpertDataset, ExpertDataset],
) -> None:
    new, old = gopher_pair
    for make in (
        lambda d, g: d.replay_buffer(32, generator=g),
        lambda d, g: d.replay_buffer(
            32, sampler=SliceSampler(slice_len=8, end_key=("next", "done")), generator=g
        ),
        lambda d, g: d.split(test_size=20, seed=1)[0].replay_buffer(32, generator=g),
        lambda d, g: d.split(test_size=20, seed=1)[1].replay_buffer(
            8, replacement=False, generator=g
        ),
    ):
        ours = make(new, torch.Generator().manual_seed(7))
        theirs = make(old, torch.Generator().manual_seed(7))
        for _ in range(3):
            same(ours.sample(), theirs.sample())
    # The old format's own buffer is a TensorStorage over whole stacks: so is the reference.
    reference = TensorDictReplayBuffer(
        storage=TensorStorage(old.td), batch_size=32, generator=torch.Generator().manual_seed(2)
    )
    ours = new.replay_buffer(32, generator=torch.Generator().manual_seed(2))
    same(ours.sample(), reference.sample())


def test_the_caller_transform_runs_after_the_stacks_are_rebuilt(
    gopher_pair: tuple[ExpertDataset, ExpertDataset],
) -> None:
    new, _ = gopher_pair
    seen = []

    def record(batch: TensorDict) -> TensorDict:
        seen.append(batch["observation"].shape)
        return batch

    batch = new.replay_buffer(4, transform=record).sample()
    assert seen == [torch.Size([4, 4, 84, 84])]
    assert "_frame_offsets" not in batch.keys()
    prefetching = new.replay_buffer(8, prefetch=2)
    for _ in range(3):
        batch = prefetching.sample()
        same(batch.exclude("index"), new[batch["index"]])


@pytest.mark.parametrize("stack", [1, 2, 4])
def test_encoding_is_exact_for_data_that_breaks_the_pattern(stack: int) -> None:
    episode = stacked_episode(12, seed=stack, stack=stack)
    obs, nxt = episode["observation"].clone(), episode["next", "observation"].clone()
    nxt[3] = torch.randint(0, 256, nxt[3].shape, dtype=torch.uint8)  # a next stack from nowhere
    obs[7] = obs[2]  # a stack that repeats an old one
    nxt[10, 0] = 99  # a shift with one changed old frame
    frames, offsets = encode_stacks(obs, nxt, first_frame=5)
    assert offsets.dtype == torch.int64 and offsets.shape == (12, 2)
    padded = torch.cat([torch.zeros(5, 6, 6, dtype=torch.uint8), frames])
    assert torch.equal(rebuild_stacks(padded, offsets[:, 0], stack), obs)
    assert torch.equal(rebuild_stacks(padded, offsets[:, 1], stack), nxt)
    # Still far fewer frames than whole stacks.
    assert frames.shape[0] < 2 * 12 * stack or stack == 1


def test_pattern_frames_cost_one_frame_per_step_and_datasets_choose_the_pairs(
    tmp_path: Path,
) -> None:
    episode = stacked_episode(10, seed=0)
    frames, offsets = encode_stacks(episode["observation"], episode["next", "observation"], 0)
    assert frames.shape[0] == 10 + 4
    assert torch.equal(offsets[:, 1], offsets[:, 0] + 1)
    with ExpertDataset.writer(
        tmp_path / "rows", source="rl_expert", env_id="Toy-v1", frame_keys=()
    ) as writer:
        writer.add_episode(episode)
    rows = ExpertDataset.open(tmp_path / "rows")
    assert rows.frames == {}
    same(rows.episode(0), episode)
    with pytest.raises(ValueError, match="frame_keys names action"):
        ExpertDataset.writer(
            tmp_path / "bad", source="rl_expert", env_id="Toy-v1", frame_keys=["action"]
        ).add_episode(episode)


def test_frame_stack_transform_in_a_plain_torchrl_buffer() -> None:
    episode = stacked_episode(9, seed=3)
    frames, offsets = encode_stacks(episode["observation"], episode["next", "observation"], 0)
    stored = episode.exclude("observation", ("next", "observation"))
    stored["_frame_offsets", "observation"] = offsets
    buffer = TensorDictReplayBuffer(
        storage=TensorStorage(stored),
        batch_size=5,
        transform=FrameStackTransform({("observation",): (frames, 4)}),
    )
    batch = buffer.sample()
    same(batch.exclude("index"), episode[batch["index"]])


def test_the_writer_stores_an_episode_that_breaks_the_pattern_exactly(tmp_path: Path) -> None:
    regular = stacked_episode(8, seed=1)
    odd = stacked_episode(8, seed=2)
    odd["next", "observation"][5, 1] = 77  # the writer's first guess (one new frame a step) fails
    with ExpertDataset.writer(tmp_path / "ds", source="rl_expert", env_id="Toy-v1") as writer:
        writer.add_episodes([regular, odd])
        writer.add_episode(regular)
    dataset = ExpertDataset.open(tmp_path / "ds")
    for index, episode in enumerate([regular, odd, regular]):
        same(dataset.episode(index), episode)
    # The failed guess was cut off: only the exact encoding's frames are in the file.
    size = (tmp_path / "ds" / "data" / "observation.frames").stat().st_size
    assert size == dataset.frames[("observation",)][0].numel()
    assert dataset.frames[("observation",)][0].shape[0] < 3 * (8 + 4) + 2 * 4


@pytest.mark.parametrize("piece", [writer_module._WRITEBACK_PIECE, 4099])
def test_frames_written_in_pieces_into_a_reused_buffer_read_back_exactly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, piece: int
) -> None:
    # Episodes of several lengths (the writer's frames buffer grows and is reused shorter),
    # alone and in batches; 200 steps of 84x84 frames are over a MiB, written in pieces.
    monkeypatch.setattr(writer_module, "_WRITEBACK_PIECE", piece)
    lengths = [200, 30, 250, 5, 120, 60, 200]
    episodes = [stacked_episode(n, seed=i, size=84) for i, n in enumerate(lengths)]
    with ExpertDataset.writer(tmp_path / "ds", source="rl_expert", env_id="Toy-v1") as writer:
        for episode in episodes[:4]:
            writer.add_episode(episode)
        writer.add_episodes(episodes[4:])
    dataset = ExpertDataset.open(tmp_path / "ds", verify=True)
    for index, episode in enumerate(episodes):
        same(dataset.episode(index), episode)
    frames = dataset.frames[("observation",)][0]
    assert frames.shape[0] == sum(lengths) + 4 * len(lengths)
