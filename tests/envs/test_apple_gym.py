"""Apple game: the gymnasium env and its agreement with the batched torchrl env."""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

import hybrid_torchrl.envs  # noqa: E402, F401  (registers the env)
from hybrid_torchrl.envs.apple import AppleGameConfig, AppleGameEnv, greedy_actions  # noqa: E402
from hybrid_torchrl.envs.apple.gym_env import ENV_ID, AppleGameGymEnv  # noqa: E402


def test_registered_and_made_with_options():
    assert ENV_ID == "HybridTorchRL/AppleGame-v0" and ENV_ID in gym.registry
    config = AppleGameConfig(width=5, height=5)
    env = gym.make(ENV_ID, obs_type="state", render_mode=None, config=config)
    obs, info = env.reset(seed=0)
    assert obs.shape == (7,) and obs.dtype == np.float32
    assert info["score"] == 0 and info["state"].shape == (7,)
    assert env.unwrapped.config == config
    env.close()


@pytest.mark.parametrize("obs_type", ["pixels", "state"])
def test_passes_gymnasium_env_checker(obs_type):
    env = gym.make(ENV_ID, obs_type=obs_type, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.close()


def test_rgb_array_render_is_a_colour_picture():
    env = AppleGameGymEnv(obs_type="pixels", render_mode="rgb_array", cell_pixels=20)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (1, 84, 84) and obs.dtype == np.uint8
    picture = env.render()
    assert picture.shape == (10 * 20, 11 * 20, 3) and picture.dtype == np.uint8
    colours = {tuple(p) for p in picture.reshape(-1, 3)[::7]}
    assert len(colours) >= 5  # walls, floor, grid, player, apple, time bar


def test_human_render_opens_a_pygame_window_headless():
    config = AppleGameConfig(episode_seconds=0.3, ticks_per_second=100)
    env = AppleGameGymEnv(obs_type="state", render_mode="human", config=config, cell_pixels=8)
    env.reset(seed=0)
    terminated = False
    while not terminated:
        _, _, terminated, truncated, _ = env.step(4)
        assert not truncated
    import pygame

    assert pygame.display.get_surface().get_size() == (11 * 8, 10 * 8)
    env.close()


def test_same_seed_same_trajectory_as_the_batched_env():
    config = AppleGameConfig(episode_seconds=3.0)  # 30 ticks: 75 steps cross two episode ends
    coin = torch.Generator().manual_seed(1)

    # Mostly greedy actions, so apples are taken, with random ones mixed in.
    gym_env = gym.make(ENV_ID, obs_type="state", config=config)
    obs, _ = gym_env.reset(seed=11)
    gym_states, gym_rewards, actions = [obs], [], []
    for _ in range(75):
        if torch.rand((), generator=coin) < 0.7:
            action = int(greedy_actions(torch.as_tensor(obs), config))
        else:
            action = int(torch.randint(0, 9, (), generator=coin))
        actions.append(action)
        obs, reward, terminated, truncated, _ = gym_env.step(action)
        gym_rewards.append(reward)
        if terminated or truncated:
            obs, _ = gym_env.reset()
        gym_states.append(obs)
    assert sum(gym_rewards) >= 5

    for batch_size in [(), (1,)]:
        env = AppleGameEnv(batch_size, obs_type="state", config=config, seed=11)
        td = env.reset()
        states, rewards = [td["state"].reshape(7)], []
        for action in actions:
            td["action"] = torch.full(batch_size, action, dtype=torch.int64)
            stepped, td = env.step_and_maybe_reset(td)
            rewards.append(float(stepped["next", "reward"].sum()))
            states.append(td["state"].reshape(7))
        np.testing.assert_array_equal(torch.stack(states).numpy(), np.stack(gym_states))
        assert rewards == gym_rewards


def test_same_seed_same_gym_trajectory_pixels():
    def run(seed):
        env = AppleGameGymEnv(obs_type="pixels")
        frames = [env.reset(seed=seed)[0]]
        for action in [5, 5, 7, 7, 8, 0, 4, 1, 2, 3] * 5:
            frames.append(env.step(action)[0])
        return np.stack(frames)

    first = run(3)
    assert np.array_equal(first, run(3))
    assert not np.array_equal(first, run(4))


def test_rejects_bad_arguments():
    with pytest.raises(ValueError, match="obs_type"):
        AppleGameGymEnv(obs_type="ram")
    with pytest.raises(ValueError, match="render_mode"):
        AppleGameGymEnv(render_mode="ansi")
    env = AppleGameGymEnv(obs_type="state")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(9)
