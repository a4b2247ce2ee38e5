"""ExpertDataset write and sampling speed against the raw speed of the disk it sits on.

Data: Atari-shaped transitions (``observation`` and ``("next", "observation")`` uint8
``[4, 84, 84]``, action, reward, done flags) in episodes of ``--episode-length`` steps, in a
temporary folder (``--dir`` chooses where). Rounds alternate the project's way and the raw
baseline; each figure is the median of ``--repeats`` rounds after one warm-up round.

Figures (MB = 10**6 bytes; higher is better for all):

- ``write_mb_per_s``: bytes per second committed by ``ExpertDataset.writer(...).add_episode``
  (append to one file per leaf, fsync, atomic ``meta.json``), against a raw sequential write of
  the same bytes to one file in the same folder, in episode-sized chunks with an fsync after each.
- ``sample_bN_mb_per_s_cold``: bytes per second of random minibatches of ``N`` transitions (both
  frames of each) drawn from ``ExpertDataset.replay_buffer``, starting each round with the
  dataset's pages dropped from the page cache (``posix_fadvise(DONTNEED)``, dataset reopened),
  against a raw sequential read of the baseline file with its pages dropped the same way.
- ``sample_bN_mb_per_s_warm``: the same with everything in the page cache, against a sequential
  read of the cached baseline file.

Usage: ``python benchmarks/bench_dataset.py [--quick] [--episodes 4] [--episode-length 500]
[--batch-sizes 32 256] [--repeats 5] [--threads 1] [--dir DIR]``
"""

from __future__ import annotations

import argparse
import functools
import gc
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import torch
from common import emit, figure, interleaved_times, note, setup_threads
from tensordict import TensorDict

from hybrid_torchrl.data import ExpertDataset

BENCHMARK = "dataset"
MB = 10**6
READ_CHUNK = 8 * 2**20


def make_episode(length: int, seed: int) -> TensorDict:
    generator = torch.Generator().manual_seed(seed)
    frames = torch.randint(0, 256, (length + 1, 4, 84, 84), dtype=torch.uint8, generator=generator)
    done = torch.zeros(length, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict(
        {
            "observation": frames[:-1].clone(),
            "action": torch.randint(0, 9, (length,), generator=generator),
            "next": {
                "observation": frames[1:].clone(),
                "reward": torch.rand(length, 1, generator=generator),
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros(length, 1, dtype=torch.bool),
            },
        },
        batch_size=[length],
    )


def nbytes(td: TensorDict) -> int:
    return sum(leaf.numel() * leaf.element_size() for leaf in td.values(True, True))


def drop_cached_pages(path: Path) -> None:
    """Evicts a file's clean pages from the page cache (this file only, no other process's)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
        os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
    finally:
        os.close(fd)


def write_dataset(folder: Path, episodes: list[TensorDict]) -> None:
    with ExpertDataset.writer(folder, source="rl_expert", env_id="Bench-v0") as writer:
        for episode in episodes:
            writer.add_episode(episode)


class Contenders:
    """The measured calls and their untimed setups, sharing one scratch folder."""

    def __init__(self, root: Path, episodes: list[TensorDict], batch_sizes: list[int], draws: dict):
        self.root = root
        self.episodes = episodes
        self.chunks = [
            torch.cat([leaf.reshape(-1).view(torch.uint8) for leaf in ep.values(True, True)])
            for ep in episodes
        ]
        self.raw_file = root / "raw.bin"
        self.sample_folder = root / "sampled"
        write_dataset(self.sample_folder, episodes)
        self.write_folder = root / "written"
        self.batch_sizes = batch_sizes
        self.draws = draws
        self.buffers: dict[int, object] = {}
        self.dataset: ExpertDataset | None = None

    # -- writing ----------------------------------------------------------------------------------

    def clear_written(self) -> None:
        shutil.rmtree(self.write_folder, ignore_errors=True)

    def write_expert_dataset(self) -> None:
        write_dataset(self.write_folder, self.episodes)

    def clear_raw(self) -> None:
        self.raw_file.unlink(missing_ok=True)

    def write_raw(self) -> None:
        with open(self.raw_file, "wb") as handle:
            for chunk in self.chunks:
                handle.write(chunk.numpy())
                handle.flush()
                os.fsync(handle.fileno())

    # -- reading ----------------------------------------------------------------------------------

    def read_raw(self) -> None:
        with open(self.raw_file, "rb", buffering=0) as handle:
            buffer = bytearray(READ_CHUNK)
            while handle.readinto(buffer):
                pass

    def drop_raw(self) -> None:
        drop_cached_pages(self.raw_file)

    def reopen(self, cold: bool) -> None:
        # Unmapped first: pages a process still maps are not dropped.
        self.buffers.clear()
        self.dataset = None
        gc.collect()
        if cold:
            for file in self.sample_folder.rglob("*.memmap"):
                drop_cached_pages(file)
        self.dataset = ExpertDataset.open(self.sample_folder, verify=False)
        for batch in self.batch_sizes:
            self.buffers[batch] = self.dataset.replay_buffer(
                batch, generator=torch.Generator().manual_seed(batch)
            )

    def sampler(self, batch: int) -> Callable[[], None]:
        def run() -> None:
            buffer = self.buffers[batch]
            for _ in range(self.draws[batch]):
                buffer.sample()

        return run


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="less data and fewer repeats")
    parser.add_argument("--episodes", type=int, default=None)
    parser.add_argument("--episode-length", type=int, default=None)
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[32, 256])
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--dir", type=Path, default=None, help="parent of the scratch folder")
    args = parser.parse_args(argv)
    episodes_count = args.episodes or (2 if args.quick else 4)
    length = args.episode_length or (200 if args.quick else 500)
    repeats = args.repeats or (3 if args.quick else 5)
    for name, value in (("episodes", episodes_count), ("episode-length", length)):
        if value < 1:
            parser.error(f"--{name} must be >= 1, got {value}")
    if repeats < 1 or any(batch < 1 for batch in args.batch_sizes):
        parser.error("--repeats and --batch-sizes must be >= 1")
    if args.dir is not None and not args.dir.is_dir():
        parser.error(f"--dir {args.dir} is not an existing folder")

    setup_threads(args.threads)
    episodes = [make_episode(length, seed) for seed in range(episodes_count)]
    total_bytes = sum(nbytes(episode) for episode in episodes)
    transitions = episodes_count * length
    per_transition = total_bytes / transitions
    # Each sampling round reads about half the dataset's bytes, whatever the batch size.
    draws = {batch: max(1, transitions // (2 * batch)) for batch in args.batch_sizes}
    root = Path(tempfile.mkdtemp(prefix="bench_dataset_", dir=args.dir))
    note(
        f"{episodes_count} episodes x {length} transitions = {total_bytes / MB:.1f} MB in {root}; "
        f"draws per sampling round: {draws}; median of {repeats} rounds after 1 warm-up"
    )
    figures = []
    try:
        bench = Contenders(root, episodes, args.batch_sizes, draws)

        times = interleaved_times(
            {"raw": bench.write_raw, "writer": bench.write_expert_dataset},
            repeats=repeats,
            setups={"raw": bench.clear_raw, "writer": bench.clear_written},
        )
        raw_write = total_bytes / times["raw"] / MB
        figures.append(
            figure(
                BENCHMARK,
                "write_mb_per_s",
                total_bytes / times["writer"] / MB,
                "raw sequential write of the same bytes, fsync per episode, MB/s",
                raw_write,
            )
        )
        bench.clear_written()
        bench.write_raw()

        for cold in (True, False):
            label = "cold" if cold else "warm"
            runs: dict[str, Callable[[], None]] = {"raw": bench.read_raw}
            setups: dict[str, Callable[[], None]] = {}
            if cold:
                setups["raw"] = bench.drop_raw
            for batch in args.batch_sizes:
                runs[f"b{batch}"] = bench.sampler(batch)
                setups[f"b{batch}"] = functools.partial(bench.reopen, cold)
            times = interleaved_times(runs, repeats=repeats, setups=setups)
            raw_read = total_bytes / times["raw"] / MB
            baseline = (
                "raw sequential read, file pages dropped from the cache, MB/s"
                if cold
                else "raw sequential read from the page cache, MB/s"
            )
            for batch in args.batch_sizes:
                seconds = times[f"b{batch}"] / draws[batch]
                rate = batch * per_transition / seconds / MB
                note(
                    f"sampling {label}, batch {batch}: {1 / seconds:.1f} batches/s, "
                    f"{batch / seconds:.0f} transitions/s"
                )
                figures.append(
                    figure(BENCHMARK, f"sample_b{batch}_mb_per_s_{label}", rate, baseline, raw_read)
                )
        bench.buffers.clear()
        bench.dataset = None
    finally:
        shutil.rmtree(root, ignore_errors=True)
    emit(figures)


if __name__ == "__main__":
    main()
