"""Replaying recorded HalfCheetah actions from a recording's first state, shared by both sides
of the comparison: it imports only numpy and gymnasium, which the project's venv and imitation's
own venv both have, so the v5 replay (ours) and the v4 replay (imitation's) run the same code."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def replay_actions(
    env_id: str, path: Path, steps: int, out: Path | None = None
) -> dict[str, float]:
    """Replays the first episode of an exported ``.npz`` (``obs``, ``acts``, ``next_obs``,
    ``rewards``, ``dones``) on ``env_id`` from its first recorded state.

    The first observation holds every joint position but the root's x (which the observation
    leaves out and which moves nothing but itself) and every velocity, so it rebuilds the state.

    Returns:
        ``steps`` (replayed) and the largest absolute differences from the recording.
    """
    import gymnasium as gym

    data = np.load(path)
    env = gym.make(env_id)
    env.reset(seed=0)
    model = env.unwrapped
    obs0 = data["obs"][0].astype(np.float64)
    nq = model.model.nq
    model.set_state(np.concatenate([[0.0], obs0[: nq - 1]]), obs0[nq - 1 :])
    observations, rewards = [], []
    for step in range(min(steps, int(data["obs"].shape[0]))):
        obs, reward, _, _, _ = env.step(data["acts"][step])
        observations.append(obs)
        rewards.append(float(reward))
        if data["dones"][step]:
            break
    env.close()
    observations, rewards = np.asarray(observations), np.asarray(rewards)
    if out is not None:
        np.savez(out, obs=observations, rewards=rewards)
    count = len(rewards)
    return {
        "steps": count,
        "max_obs_error": float(np.abs(observations - data["next_obs"][:count]).max()),
        "max_reward_error": float(np.abs(rewards - data["rewards"][:count]).max()),
    }
