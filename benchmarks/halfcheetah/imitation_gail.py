"""The `imitation` library's GAIL on HalfCheetah, run inside ``.venv-imitation``.

It must not import hybrid_torchrl (that lives in another virtual environment with another
gymnasium): it reads the expert transitions that ``pipeline.export_transitions`` wrote as
``.npz``, trains imitation 1.0.1's GAIL with stable-baselines3's PPO on gymnasium 0.29's
``HalfCheetah-v4`` for a fixed number of environment steps, and writes

* ``OUT/result.json``: training seconds (wall and CPU, of ``trainer.train`` alone), the steps
  run, versions, threads, hyperparameters, and the trained policy's returns on ``HalfCheetah-v4`` (a cross-check; the benchmark's figures
  come from the exported policy run on ``HalfCheetah-v5`` beside every other policy);
* ``OUT/policy.npz``: the PPO actor's linear layers in order (``weight_i``, ``bias_i``; tanh
  between them, SB3's default ``MlpPolicy``), so the benchmark can rebuild it without SB3.

The hyperparameters match hybrid-torchrl's GAILConfig defaults (OpenAI Baselines' GAIL and ppo1
MuJoCo values) where imitation has the same knob: PPO ``n_steps`` = frames per batch, 10 epochs
of minibatch 64, Adam 3e-4, clip 0.2, gamma 0.995, GAE lambda 0.97, no entropy bonus, 100x100
tanh layers for the policy and the value; the discriminator (imitation's ``BasicRewardNet``,
100x100, with its ``RunningNorm`` input layer as in imitation's examples) takes one Adam step
(3e-4) on ``frames_per_batch`` expert and as many policy pairs after every ``g_step`` PPO batches
(``gen_train_timesteps = g_step * n_steps``, ``n_disc_updates_per_round = 1``).

``--replay-check STEPS`` instead replays the first recorded episode's actions from its first
state on ``HalfCheetah-v4``, prints the largest observation and reward differences from the
recording (JSON) and, with ``--replay-out FILE``, saves the replay for comparison with v5's.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from replay import replay_actions  # this script's folder is on sys.path when it runs

ENV_ID = "HalfCheetah-v4"


def _transitions(path: Path):
    from imitation.data.types import Transitions

    data = np.load(path)
    size = data["obs"].shape[0]
    return Transitions(
        obs=data["obs"],
        acts=data["acts"],
        infos=np.array([{}] * size),
        next_obs=data["next_obs"],
        dones=data["dones"].astype(bool),
    )


def _actor_layers(policy) -> list[torch.nn.Linear]:
    layers = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    return [*layers, policy.action_net]


def _evaluate(model, episodes: int, episode_steps: int, seed: int) -> list[float]:
    returns = []
    for episode in range(episodes):
        env = gym.make(ENV_ID, max_episode_steps=episode_steps)
        obs, _ = env.reset(seed=seed + episode)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
        env.close()
    return returns


def train(args: argparse.Namespace) -> dict:
    """Trains imitation's GAIL on the exported transitions; returns the result record."""
    import imitation
    import stable_baselines3
    from imitation.algorithms.adversarial.gail import GAIL
    from imitation.rewards.reward_nets import BasicRewardNet
    from imitation.util import logger as imit_logger
    from imitation.util.networks import RunningNorm
    from imitation.util.util import make_vec_env
    from stable_baselines3 import PPO
    from stable_baselines3.common.logger import configure as sb3_logger
    from stable_baselines3.ppo import MlpPolicy

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    round_steps = args.g_step * args.frames_per_batch
    if args.steps < round_steps:
        raise ValueError(
            f"--steps must be at least g_step * frames_per_batch = {round_steps}, got {args.steps}"
        )
    transitions = _transitions(Path(args.demos))
    rng = np.random.default_rng(args.seed)
    venv = make_vec_env(ENV_ID, rng=rng, n_envs=1, max_episode_steps=args.episode_steps)
    learner = PPO(
        env=venv,
        policy=MlpPolicy,
        n_steps=args.frames_per_batch,
        batch_size=min(64, args.frames_per_batch),
        n_epochs=10,
        learning_rate=3e-4,
        gamma=0.995,
        gae_lambda=0.97,
        clip_range=0.2,
        ent_coef=0.0,
        vf_coef=1.0,
        max_grad_norm=1e9,
        policy_kwargs={"net_arch": {"pi": [100, 100], "vf": [100, 100]}},
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    # A logger of its own: without one, SB3's learn() makes a log folder under the system's
    # temporary directory at every run and leaves it there.
    learner.set_logger(sb3_logger(str(out / "sb3"), format_strings=[]))
    reward_net = BasicRewardNet(
        venv.observation_space,
        venv.action_space,
        normalize_input_layer=RunningNorm,
        hid_sizes=(100, 100),
    )
    trainer = GAIL(
        demonstrations=transitions,
        demo_batch_size=args.frames_per_batch,
        gen_replay_buffer_capacity=round_steps,
        n_disc_updates_per_round=1,
        gen_train_timesteps=round_steps,
        venv=venv,
        gen_algo=learner,
        reward_net=reward_net,
        disc_opt_kwargs={"lr": 3e-4},
        log_dir=str(out / "log"),
        custom_logger=imit_logger.configure(str(out / "log"), format_strs=[]),
        allow_variable_horizon=True,
    )
    steps = (args.steps // round_steps) * round_steps
    # The training alone, as the hybrid-torchrl side times its training loop (train/cpu_seconds):
    # building the SB3 PPO and the trainer takes more CPU than a --quick run's training.
    started, cpu = time.perf_counter(), time.process_time()
    trainer.train(steps)
    seconds, cpu_seconds = time.perf_counter() - started, time.process_time() - cpu
    layers = _actor_layers(learner.policy)
    arrays = {}
    for index, layer in enumerate(layers):
        arrays[f"weight_{index}"] = layer.weight.detach().cpu().numpy()
        arrays[f"bias_{index}"] = layer.bias.detach().cpu().numpy()
    np.savez(out / "policy.npz", **arrays)
    returns = _evaluate(learner, args.eval_episodes, args.episode_steps, args.seed + 50_000)
    result = {
        "seconds": seconds,
        "cpu_seconds": cpu_seconds,
        "steps": int(learner.num_timesteps),
        "requested_steps": steps,
        "env_id": ENV_ID,
        "v4_returns": returns,
        "threads": torch.get_num_threads(),
        "demo_transitions": len(transitions),
        "versions": {
            "imitation": imitation.__version__,
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gym.__version__,
            "torch": torch.__version__,
            "mujoco": __import__("mujoco").__version__,
        },
    }
    (out / "result.json").write_text(json.dumps(result, indent=2))
    return result


def replay_check(demos: Path, steps: int, out: Path | None = None) -> dict:
    """Replays the first recorded episode's actions on HalfCheetah-v4 from its first state
    (rebuilt as ``pipeline.replay_check`` does on v5) and saves the replay to ``out``."""
    return replay_actions(ENV_ID, demos, steps, out)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--demos", required=True, help="the .npz of expert transitions")
    parser.add_argument("--out", help="output folder (training)")
    parser.add_argument("--steps", type=int, default=0, help="environment steps of GAIL")
    parser.add_argument("--frames-per-batch", type=int, default=1024)
    parser.add_argument("--g-step", type=int, default=3)
    parser.add_argument("--episode-steps", type=int, default=1000)
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--replay-check", type=int, default=0, metavar="STEPS")
    parser.add_argument("--replay-out", help="where --replay-check saves its replay (.npz)")
    args = parser.parse_args(argv)
    if not Path(args.demos).is_file():
        raise FileNotFoundError(f"no expert transitions at {args.demos}")
    if args.replay_check:
        out = Path(args.replay_out) if args.replay_out else None
        print(json.dumps(replay_check(Path(args.demos), args.replay_check, out)))
        return 0
    if not args.out:
        parser.error("--out is needed for training")
    print(json.dumps(train(args)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
