"""Expert dataset I/O: durable episode writes, checked opens, and replay-buffer sampling.

Data: Atari-shaped transitions (``observation`` and ``("next", "observation")`` uint8 [4, 84, 84])
in episodes of 500 steps, written to a temporary folder. Each figure is the median of
``--repeats`` runs after one warm-up run; the baseline runs in the same process on the same data.

Figures (higher is better for all):
- ``write``: transitions/s of ``ExpertDataset.writer(...).add_episode`` (append, fsync, atomic
  meta.json) against ``TensorDict.memmap`` of each episode into its own folder (no fsync).
- ``open_verified`` / ``open_sizes_only``: datasets opened per second with ``verify=True`` / ``False``
  against ``TensorDict.load_memmap`` of a folder holding the same data (which checks nothing).
- ``sample``: batches of 32 per second from ``ExpertDataset.replay_buffer`` (memory-mapped, page
  cache warm) against a ``TensorDictReplayBuffer`` over a ``TensorStorage`` of the same data in RAM.

Usage: ``python benchmarks/dataset_io.py [--transitions 2000] [--repeats 5]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer, TensorStorage

from hybrid_torchrl.data import ExpertDataset

EPISODE_LENGTH = 500


def _episode(length: int, seed: int) -> TensorDict:
    generator = torch.Generator().manual_seed(seed)
    frames = torch.randint(0, 256, (length + 1, 4, 84, 84), dtype=torch.uint8, generator=generator)
    done = torch.zeros(length, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict(
        {
            "observation": frames[:-1],
            "action": torch.randint(0, 8, (length,), generator=generator),
            "next": {
                "observation": frames[1:],
                "reward": torch.rand(length, 1, generator=generator),
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros(length, 1, dtype=torch.bool),
            },
        },
        batch_size=[length],
    )


def _median_time(
    run: Callable[[int], None], repeats: int, cleanup: Callable[[int], None] | None = None
) -> float:
    times = []
    for repeat in range(-1, repeats):  # repeat -1 is the warm-up
        start = time.perf_counter()
        run(repeat)
        if repeat >= 0:
            times.append(time.perf_counter() - start)
        if cleanup is not None:
            cleanup(repeat)
    return statistics.median(times)


def _figure(metric: str, value: float, baseline: str, baseline_value: float) -> None:
    print(
        json.dumps(
            {
                "benchmark": "dataset_io",
                "metric": metric,
                "value": round(value, 3),
                "baseline": baseline,
                "baseline_value": round(baseline_value, 3),
                "ratio": round(value / baseline_value, 4),
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transitions", type=int, default=2_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--samples", type=int, default=200, help="batches per sampling run")
    args = parser.parse_args()
    print(json.dumps({"torch_threads": torch.get_num_threads()}))
    episodes = [
        _episode(EPISODE_LENGTH, seed) for seed in range(args.transitions // EPISODE_LENGTH)
    ]
    total = sum(episode.batch_size[0] for episode in episodes)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)

        def write_dataset(repeat: int) -> None:
            with ExpertDataset.writer(
                root / f"ds{repeat}", source="rl_expert", env_id="ALE/Gopher-v5"
            ) as writer:
                for episode in episodes:
                    writer.add_episode(episode)

        def write_memmap(repeat: int) -> None:
            for index, episode in enumerate(episodes):
                episode.memmap(root / f"td{repeat}" / str(index))

        def remove(prefix: str) -> Callable[[int], None]:
            # Keeps the disk use to two copies; ds0 is kept for the figures below.
            return lambda repeat: repeat != 0 and shutil.rmtree(root / f"{prefix}{repeat}")

        ours = _median_time(write_dataset, args.repeats, remove("ds"))
        theirs = _median_time(write_memmap, args.repeats, remove("td"))
        _figure(
            "write_transitions_per_s", total / ours, "TensorDict.memmap per episode", total / theirs
        )

        dataset_path = root / "ds0"
        whole = torch.cat(episodes, 0)
        whole.memmap(root / "whole")
        baseline_open = _median_time(lambda _: TensorDict.load_memmap(root / "whole"), args.repeats)
        for metric, verify in (("open_verified_per_s", True), ("open_sizes_only_per_s", False)):
            ours = _median_time(
                lambda _, v=verify: ExpertDataset.open(dataset_path, verify=v), args.repeats
            )
            _figure(metric, 1 / ours, "TensorDict.load_memmap", 1 / baseline_open)

        dataset = ExpertDataset.open(dataset_path)
        from_disk = dataset.replay_buffer(32)
        in_ram = TensorDictReplayBuffer(storage=TensorStorage(whole.clone()), batch_size=32)

        def sampler(buffer: TensorDictReplayBuffer) -> Callable[[int], None]:
            def run(_: int) -> None:
                for _ in range(args.samples):
                    buffer.sample()

            return run

        ours = _median_time(sampler(from_disk), args.repeats)
        theirs = _median_time(sampler(in_ram), args.repeats)
        _figure(
            "sample_batches_per_s",
            args.samples / ours,
            "TensorStorage in RAM",
            args.samples / theirs,
        )


if __name__ == "__main__":
    main()
