"""Gopher env throughput: the batched torchrl env through a torchrl Collector vs raw ale-py.

Figures (agent steps per second, frame skip 4; higher is better for every metric):

- ``vector_collector``: ``torchrl.collectors.Collector`` with a random policy over
  ``make_gopher_env(N)`` (ale-py's C++ vector env as one batched torchrl env), default collector
  settings. Baseline: ale-py's ``AtariVectorEnv`` with the same N, threads and preprocessing,
  stepped directly with random actions. The goal is a ratio >= 0.8.
- ``vector_collector_same_td``: the same with ``return_same_td=True`` (the collector hands out
  its own buffer instead of a copy, as when each batch goes straight into a replay buffer).
- ``vector_collector_pinned``: ``vector_collector`` with ale-py's worker threads pinned to the
  cores from ``--pin-offset`` on (``make_gopher_env(thread_affinity_offset=...)``). Baseline: the
  raw vector env pinned the same way. The raw env steps back to back; the collector runs Python
  between steps, and an unpinned worker woken after that gap can land on the busy core.
- ``single_collector``: a Collector over ``make_gopher_env(backend="single")`` (one game,
  preprocessing in torch). Baseline: gymnasium's ``ALE/Gopher-v5`` at frame skip 4 without any
  preprocessing, stepped directly with random actions.

Baseline and candidates are timed in turns within each repeat (the machine is shared), each
built anew for its turn and closed after it so that no other env is alive while one is timed;
the first batch of each turn is a warm-up, and each figure is the median over the repeats. Prints the
thread counts, then one JSON object per figure.

Run: ``.venv/bin/python benchmarks/bench_gopher_env.py [--quick] [--num-envs 8] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
from torchrl.collectors import Collector

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import note, setup_threads  # noqa: E402

from hybrid_torchrl.envs.atari import GOPHER_ENV_ID, make_gopher_env
from hybrid_torchrl.envs.atari.constants import DEFAULT_MAX_EPISODE_STEPS, GOPHER_ROM

Timer = Callable[[int], float]


def raw_vector_stepper(
    num_envs: int, num_threads: int, seed: int, thread_affinity_offset: int = -1
) -> tuple[Timer, Callable]:
    """ale-py's vector env with the settings ``make_gopher_env`` uses; returns a timer and
    the env's ``close``."""
    from ale_py.vector_env import AtariVectorEnv

    env = AtariVectorEnv(
        GOPHER_ROM,
        num_envs,
        num_threads=num_threads,
        thread_affinity_offset=thread_affinity_offset,
        max_num_frames_per_episode=DEFAULT_MAX_EPISODE_STEPS * 4,
        autoreset_mode="NextStep",
        reward_clipping=False,
        use_fire_reset=False,
    )
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    num_actions = int(env.single_action_space.n)

    def run(steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps):
            env.step(rng.integers(0, num_actions, num_envs))
        return steps * num_envs / (time.perf_counter() - start)

    return run, env.close


def raw_single_stepper(seed: int) -> tuple[Timer, Callable]:
    """gymnasium's ALE/Gopher-v5 at frame skip 4, no preprocessing; returns a timer and the
    env's ``close``."""
    import ale_py
    import gymnasium as gym

    gym.register_envs(ale_py)
    env = gym.make(GOPHER_ENV_ID, frameskip=4, repeat_action_probability=0.0)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)

    def run(steps: int) -> float:
        start = time.perf_counter()
        for _ in range(steps):
            _, _, terminated, truncated, _ = env.step(int(rng.integers(0, 8)))
            if terminated or truncated:
                env.reset()
        return steps / (time.perf_counter() - start)

    return run, env.close


def collector_stepper(collector: Collector, frames_per_batch: int) -> tuple[Timer, Callable]:
    """Returns a timer of one collector batch, and the collector's ``shutdown``."""
    iterator = iter(collector)

    def run(_: int) -> float:
        start = time.perf_counter()
        next(iterator)
        return frames_per_batch / (time.perf_counter() - start)

    return run, collector.shutdown


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 repeats of half-size batches")
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--frames-per-batch", type=int, default=None, help="default: 128 per env")
    parser.add_argument(
        "--single-frames", type=int, default=None, help="frames per single-env batch (256)"
    )
    parser.add_argument("--repeats", type=int, default=None, help="default: 5 (quick: 3)")
    parser.add_argument(
        "--num-threads", type=int, default=0, help="ale-py C++ threads (0: per core)"
    )
    parser.add_argument(
        "--pin-offset", type=int, default=0, help="first core of the pinned rows' threads"
    )
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    steps_per_env = 64 if args.quick else 128
    if args.frames_per_batch is None:
        args.frames_per_batch = steps_per_env * args.num_envs
    args.single_frames = args.single_frames or 2 * steps_per_env
    args.repeats = args.repeats or (3 if args.quick else 5)
    if args.num_envs < 1 or args.repeats < 1:
        raise ValueError(
            f"--num-envs and --repeats must be >= 1, got {args.num_envs} and {args.repeats}"
        )
    if args.frames_per_batch % args.num_envs:
        raise ValueError(
            f"--frames-per-batch ({args.frames_per_batch}) must be a multiple of --num-envs "
            f"({args.num_envs})"
        )
    setup_threads(args.torch_threads)
    n = args.num_envs
    fpb = args.frames_per_batch
    note(
        f"ale_vector_threads: {args.num_threads or os.cpu_count()}, num_envs: {n}, "
        f"frames_per_batch: {fpb}, single_frames: {args.single_frames}, repeats: {args.repeats}"
    )

    # Each contender is built, warmed up, timed and closed in turn, so that no other env is
    # alive while one is timed: two idle vector envs beside the timed one (each with its
    # emulators and ale-py thread pool) slowed raw AtariVectorEnv(8) by 6-24 % in four paired
    # trials here, and the figures moved with which envs happened to be alive.
    def vector_collector(pin: int = -1, **options) -> tuple[Timer, Callable]:
        env = make_gopher_env(
            n, seed=args.seed, num_threads=args.num_threads, thread_affinity_offset=pin
        )
        collector = Collector(env, None, frames_per_batch=fpb, total_frames=-1, **options)
        return collector_stepper(collector, fpb)

    makers: dict[str, Callable[[], tuple[Timer, Callable]]] = {
        "raw_vector": lambda: raw_vector_stepper(n, args.num_threads, args.seed),
        "raw_single": lambda: raw_single_stepper(args.seed),
        "vector_collector": lambda: vector_collector(),
        "vector_collector_same_td": lambda: vector_collector(return_same_td=True),
        "raw_vector_pinned": lambda: raw_vector_stepper(
            n, args.num_threads, args.seed, args.pin_offset
        ),
        "vector_collector_pinned": lambda: vector_collector(pin=args.pin_offset),
        "single_collector": lambda: collector_stepper(
            Collector(
                make_gopher_env(backend="single", seed=args.seed),
                None,
                frames_per_batch=args.single_frames,
                total_frames=-1,
            ),
            args.single_frames,
        ),
    }
    steps = {
        "raw_vector": fpb // n,
        "raw_vector_pinned": fpb // n,
        "raw_single": args.single_frames,
    }
    results: dict[str, list[float]] = {name: [] for name in makers}
    names = list(makers)
    for repeat in range(args.repeats):
        # Alternate the order so that drifts in the machine's load hit every figure alike.
        for name in names if repeat % 2 == 0 else names[::-1]:
            timer, close = makers[name]()
            timer(steps.get(name, 0))  # warm-up, not counted
            results[name].append(timer(steps.get(name, 0)))
            close()

    median = {name: statistics.median(values) for name, values in results.items()}
    figures = (
        ("vector_collector", "raw_vector", f"ale_py.AtariVectorEnv({n}) random actions"),
        ("vector_collector_same_td", "raw_vector", f"ale_py.AtariVectorEnv({n}) random actions"),
        (
            "vector_collector_pinned",
            "raw_vector_pinned",
            f"ale_py.AtariVectorEnv({n}) random actions, threads pinned from core "
            f"{args.pin_offset}",
        ),
        ("single_collector", "raw_single", "gymnasium ALE/Gopher-v5 frameskip=4, no preprocessing"),
    )
    for name, baseline, label in figures:
        print(
            json.dumps(
                {
                    "benchmark": "gopher_env",
                    "metric": f"agent_steps_per_s/{name}",
                    "value": round(median[name], 1),
                    "baseline": label,
                    "baseline_value": round(median[baseline], 1),
                    "ratio": round(median[name] / median[baseline], 3),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
