"""Gopher footage: the evaluation stage keeps a few episodes with the colour screen, and
``blindtest make`` turns them into clips (rollouts alone keep no frames)."""

from __future__ import annotations

import shutil
from pathlib import Path

# The `atari` extra is part of `dev`: without ale-py these tests fail here, not skip.
import ale_py  # noqa: F401
import numpy as np
import pytest
import torch
from PIL import Image
from tensordict import TensorDictBase

from hybrid_torchrl.apps.blindtest.clips import indexed_frames, make_clips
from hybrid_torchrl.apps.blindtest.kit import clip_file
from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.atari.proxy import GopherHumanProxy
from hybrid_torchrl.envs.atari.screen import ScreenTransform, screen_rgb
from hybrid_torchrl.experiments.chain import evaluate_agent, open_run, record_footage
from hybrid_torchrl.experiments.config import load_config
from hybrid_torchrl.experiments.layout import RunLayout
from hybrid_torchrl.experiments.tasks import apple_task, gopher_task


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread, as the smoke profile runs: on a busy machine more threads make each
    small op wait for workers (milliseconds per step)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def gif_frames(path: Path) -> list[np.ndarray]:
    image = Image.open(path)
    frames = []
    for index in range(image.n_frames):
        image.seek(index)
        frames.append(np.asarray(image.convert("RGB")))
    return frames


def test_screen_transform_gives_ales_colour_screen() -> None:
    from torchrl.envs import TransformedEnv

    from hybrid_torchrl.envs.atari import make_gopher_env

    env = TransformedEnv(make_gopher_env(backend="single", seed=1), ScreenTransform())
    state = env.reset()
    for step in range(40):
        state.set("action", torch.tensor((3, 4, 1, 6)[step % 4]))
        state = env.step_mdp(env.step(state))
        colour = screen_rgb(state["screen"], state["screen_palette"])
        assert np.array_equal(colour.numpy(), env.base_env.rgb_frame())
    assert state["screen"].shape == (210, 160) and state["screen"].dtype == torch.uint8
    env.close()


def test_indexed_frames_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match="screen_palette"):
        indexed_frames(torch.zeros(2, 4, 4, dtype=torch.uint8), torch.zeros(2, 128, 3))
    with pytest.raises(ValueError, match="2 screens but 3 palettes"):
        indexed_frames(
            torch.zeros(2, 4, 4, dtype=torch.uint8), torch.zeros(3, 256, 3, dtype=torch.uint8)
        )


class RandomPolicy:
    """Uniform random Gopher actions, for a cheap machine agent."""

    def __init__(self, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(seed)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = torch.randint(8, tensordict.batch_size, generator=self.generator)
        tensordict.set("action", action)
        return tensordict


@pytest.mark.slow
def test_gopher_footage_then_blindtest_clips(tmp_path: Path) -> None:
    config = load_config(
        "gopher",
        "smoke",
        [
            "evaluation.episodes=1",
            "evaluation.num_envs=1",
            "evaluation.clip_episodes=1",
            "env.game.max_episode_steps=120",
            # 6 s of play (90 agent steps) per footage episode keeps the test short; Gopher's
            # screen stands still for its first ~60 steps, so the clips show the whole episode.
            "evaluation.footage_seconds=6",
        ],
    )
    task = gopher_task(config)
    run = open_run(task, config, tmp_path / "run", progress=False)
    layout = run.layout
    agents = {"human_proxy": GopherHumanProxy(seed=3), "dqn": RandomPolicy(seed=4)}
    for name, policy in agents.items():
        evaluate_agent(run, name, policy, layout.rollouts(name))
        record_footage(run, name, policy, layout.footage(name))
    run = layout.path

    for name in agents:
        rollouts = ExpertDataset.open(run / "rollouts" / name)
        footage = ExpertDataset.open(run / "footage" / name)
        # The proxy keeps its label everywhere; a machine agent is "agent".
        expected = "human_proxy" if name == "human_proxy" else "agent"
        assert rollouts.source == footage.source == expected
        assert footage.env_id == rollouts.env_id == "ALE/Gopher-v5"
        assert footage.num_episodes == 1 and footage.episode_lengths == [90]
        assert footage.user_metadata["fps"] == 15
        keys = set(footage.td.keys(include_nested=True, leaves_only=True))
        assert {"screen", "screen_palette"} <= keys
        assert "observation" not in keys and ("next", "screen") not in keys
        assert "screen" not in set(rollouts.td.keys())
        assert bool(footage.td["next", "truncated"][89]) and bool(footage.td["next", "done"][89])

    # Without footage, Gopher rollouts cannot be rendered: the error says what to do.
    shutil.move(run / "footage", tmp_path / "footage")
    with pytest.raises(ValueError, match="record footage"):
        make_clips(run, clips_per_agent=1, seconds=1.0, seed=0, sample=False, allow_proxy=True)
    shutil.move(tmp_path / "footage", run / "footage")

    kit = make_clips(run, clips_per_agent=1, seconds=6.0, seed=0, min_size=0, allow_proxy=True)
    assert sorted(kit.agent_of(c) for c in kit.clip_ids) == ["dqn", "human_proxy"]
    for clip_id in kit.clip_ids:
        label = kit.labels["clips"][clip_id]
        assert label["dataset"] == f"footage/{label['agent']}"
        assert label["source"] == ("human_proxy" if label["agent"] == "human_proxy" else "agent")
        frames = gif_frames(clip_file(kit.path, clip_id))
        assert frames[0].shape == (210, 160, 3)
        # The game moves (a GIF merges equal neighbouring frames, so 1 frame = a still picture),
        # and the frames are the colour screen, not grayscale.
        assert len(frames) > 10
        assert len({frame.tobytes() for frame in frames}) > 10
        assert not np.array_equal(frames[0][..., 0], frames[0][..., 1])


def test_apple_has_no_footage_and_its_clips_render_from_states(tmp_path: Path) -> None:
    from hybrid_torchrl.envs.apple.proxy import AppleHumanProxy

    config = load_config("apple", "smoke", ["evaluation.episodes=2", "evaluation.num_envs=2"])
    task = apple_task(config)
    assert task.make_footage_env is None
    run = open_run(task, config, tmp_path / "run", progress=False)
    layout: RunLayout = run.layout
    policy = AppleHumanProxy(task.make_env.keywords["game"], seed=0)
    evaluate_agent(run, "human_proxy", policy, layout.rollouts("human_proxy"))
    assert record_footage(run, "human_proxy", policy, layout.footage("human_proxy")) is None
    assert not layout.footage_dir.exists()
    kit = make_clips(
        layout.path, clips_per_agent=2, seconds=2.0, seed=0, sample=False, allow_proxy=True
    )
    assert {kit.labels["clips"][c]["dataset"] for c in kit.clip_ids} == {"rollouts/human_proxy"}
    frames = gif_frames(clip_file(kit.path, kit.clip_ids[0]))
    assert len({frame.tobytes() for frame in frames}) > 1
