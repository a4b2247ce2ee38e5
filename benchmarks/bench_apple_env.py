"""Apple game steps per second: the batched torchrl env against the gymnasium env in a loop.

Candidate: :class:`~hybrid_torchrl.envs.apple.AppleGameEnv` with ``B`` games stepped together
by ``step_and_maybe_reset`` (what a torchrl collector calls), random actions drawn beforehand.
Baseline: ``gymnasium.make("HybridTorchRL/AppleGame-v0")`` stepped one game at a time in a
Python loop, reset at the end of each episode. Both with the compact state and with 84x84
grayscale frames. Rounds alternate baseline and candidates; medians of ``--repeats`` rounds after
one warm-up round.

Figures (higher is better for all):

- ``{state,pixels}_steps_per_s_batch_B``: game ticks per second summed over the batch, against the
  gymnasium env's ticks per second. Goals at batch 4096 on CPU: ratio >= 100 with the state,
  >= 10 with frames.
- ``pixels_obs_bytes_per_s_batch_B``: bytes of ``"observation"`` frames produced per second,
  against this machine's memory bandwidth: bytes per second of a large uint8 tensor copy timed in
  the same rounds (the ratio is the fraction of a plain copy's speed the env reaches).

If a goal is missed the script profiles the batched env at the largest batch and prints the
functions that dominate (``--profile`` does it in any case).

Usage: ``python benchmarks/bench_apple_env.py [--quick] [--batches 1 64 1024 4096]
[--steps 50] [--gym-steps 300] [--repeats 5] [--threads 1] [--profile]``
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

import gymnasium as gym
import torch
from common import emit, figure, interleaved_times, note, profile, setup_threads
from tensordict import TensorDictBase

import hybrid_torchrl.envs  # noqa: F401  (registers HybridTorchRL/AppleGame-v0)
from hybrid_torchrl.envs.apple import ENV_ID, NUM_ACTIONS, AppleGameEnv

BENCHMARK = "apple_env"
GOALS = {"state": 100.0, "pixels": 10.0}
GOAL_BATCH = 4096
FRAME_SIZE = 84


def gym_round(obs_type: str, steps: int, seed: int) -> Callable[[], None]:
    env = gym.make(ENV_ID, obs_type=obs_type, frame_size=FRAME_SIZE)
    env.reset(seed=seed)
    actions = torch.randint(0, NUM_ACTIONS, (steps,), generator=torch.Generator().manual_seed(seed))
    actions = actions.tolist()

    def run() -> None:
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()

    return run


def batched_round(obs_type: str, batch: int, steps: int, seed: int) -> Callable[[], None]:
    env = AppleGameEnv((batch,), obs_type=obs_type, frame_size=FRAME_SIZE, seed=seed)
    generator = torch.Generator().manual_seed(seed)
    actions = torch.randint(0, NUM_ACTIONS, (steps, batch), generator=generator)
    state: dict[str, TensorDictBase] = {"td": env.reset()}

    def run() -> None:
        td = state["td"]
        for action in actions:
            td.set("action", action)
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td

    return run


def copy_round(megabytes: int) -> Callable[[], None]:
    source = torch.randint(0, 256, (megabytes * 2**20,), dtype=torch.uint8)
    target = torch.empty_like(source)

    def run() -> None:
        target.copy_(source)

    return run


def profile_env(obs_type: str, batch: int, steps: int) -> None:
    run = batched_round(obs_type, batch, steps, seed=1)
    run()  # warm-up outside the profile
    profile(f"AppleGameEnv({batch}) obs_type={obs_type}, {steps} steps", run)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--steps", type=int, default=None, help="batched env steps per round")
    parser.add_argument("--gym-steps", type=int, default=None, help="gymnasium steps per round")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--copy-mb", type=int, default=None, help="size of the timed copy")
    parser.add_argument("--obs-types", nargs="+", default=["state", "pixels"])
    parser.add_argument("--profile", action="store_true", help="profile even if goals are met")
    args = parser.parse_args(argv)
    steps = args.steps or (20 if args.quick else 50)
    gym_steps = args.gym_steps or (150 if args.quick else 300)
    repeats = args.repeats or (3 if args.quick else 5)
    copy_mb = args.copy_mb or (64 if args.quick else 256)
    for name, value in (("steps", steps), ("gym-steps", gym_steps), ("repeats", repeats)):
        if value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")
    if any(batch < 1 for batch in args.batches):
        parser.error(f"--batches must all be >= 1, got {args.batches}")
    unknown = set(args.obs_types) - set(GOALS)
    if unknown:
        parser.error(f"--obs-types must be among {sorted(GOALS)}, got {sorted(unknown)}")

    setup_threads(args.threads)
    note(
        f"{steps} batched steps and {gym_steps} gymnasium steps per round, median of {repeats} "
        f"rounds after 1 warm-up; frames {FRAME_SIZE}x{FRAME_SIZE}; copy of {copy_mb} MiB"
    )
    figures = []
    missed = []
    for obs_type in args.obs_types:
        runs: dict[str, Callable[[], None]] = {"gym": gym_round(obs_type, gym_steps, seed=0)}
        for batch in args.batches:
            runs[f"batch_{batch}"] = batched_round(obs_type, batch, steps, seed=0)
        if obs_type == "pixels":
            runs["copy"] = copy_round(copy_mb)
        times = interleaved_times(runs, repeats=repeats)
        gym_rate = gym_steps / times["gym"]
        baseline = f"gymnasium {ENV_ID} ({obs_type}), python loop, 1 game, steps/s"
        for batch in args.batches:
            rate = batch * steps / times[f"batch_{batch}"]
            figures.append(
                figure(BENCHMARK, f"{obs_type}_steps_per_s_batch_{batch}", rate, baseline, gym_rate)
            )
            if batch == GOAL_BATCH:
                ratio = rate / gym_rate
                met = ratio >= GOALS[obs_type]
                note(
                    f"goal {obs_type} batch {batch}: >= {GOALS[obs_type]:g}x, measured "
                    f"{ratio:.1f}x: {'met' if met else 'MISSED'}"
                )
                if not met:
                    missed.append((obs_type, batch))
        if obs_type == "pixels":
            bandwidth = copy_mb * 2**20 / times["copy"]
            frame_bytes = FRAME_SIZE * FRAME_SIZE  # one uint8 grayscale frame per game tick
            copy_name = f"torch uint8 copy of {copy_mb} MiB, bytes/s"
            for batch in args.batches:
                rate = batch * steps / times[f"batch_{batch}"]
                figures.append(
                    figure(
                        BENCHMARK,
                        f"pixels_obs_bytes_per_s_batch_{batch}",
                        rate * frame_bytes,
                        copy_name,
                        bandwidth,
                    )
                )
    for obs_type, batch in missed or []:
        profile_env(obs_type, batch, steps)
    if args.profile and not missed:
        for obs_type in args.obs_types:
            profile_env(obs_type, max(args.batches), steps)
    emit(figures)


if __name__ == "__main__":
    main()
