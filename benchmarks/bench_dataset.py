"""ExpertDataset at scale: commit and open cost against the episode count, write speed against
``dd``, sampling against an in-RAM torchrl storage, and disk use per Gopher transition.

Data, in a temporary folder (``--dir`` chooses where, so that ``dd`` runs on the same disk):

- small episodes for the scale figures: ``--small-length`` steps of 4-float observations (the
  shape of the issue's measurement), in two datasets of ``200`` and ``--episodes`` episodes
  (100,000 by default; the large one is filled with ``add_episodes`` in batches of 1,000, the
  same format as single commits);
- Gopher-shaped frame episodes for the speed figures: ``uint8 [4, 84, 84]`` frame stacks (one
  new random frame a step, zeros before the first, as ale-py stacks them), a 100-float compact
  state and its next twin, teacher Q-values, action, reward and done flags; ``--frame-episodes``
  distinct episodes of ``--frame-length`` steps (the sampling, disk-use and verify figures read
  a dataset of these); each write round appends ``--appends`` of them, taking them in turn (12
  in ``--quick``, 24 otherwise).

Figures (MB = 10**6 bytes; "lower"/"higher" says which way is better; ``ratio`` is value over
baseline):

- ``commit_ms_at_N_episodes`` (lower): one ``add_episode`` commit to the dataset of N episodes,
  against one to the dataset of 200 episodes, interleaved. Goal: ratio <= 1.5.
- ``open_ms_at_N_episodes`` (lower): ``ExpertDataset.open(verify=False)`` of the large dataset,
  against the 200-episode one. Goal: value < 1000 ms.
- ``write_mb_per_s`` (higher): steady-state appends. Each round makes a new dataset and
  commits its first episode untimed (that creates ``meta.json``, the index and the data files
  and fixes the layout, a one-off cost per dataset), then times ``--appends`` further
  ``add_episode`` calls of frame episodes, each committed (fsynced) before the call returns;
  the figure is their transition bytes (what the caller hands to ``add_episode``) per second.
  Baseline: ``dd if=/dev/zero of=<new file> bs=<one episode's transition bytes>
  count=<appends> oflag=dsync`` in the same folder (each block on disk before the next; dd's
  own figure leaves out opening its file). Goal: ratio >= 0.6.
- ``write_mb_per_s_on_disk`` (higher): the same timed appends, counting the bytes they add to
  the dataset's files (frames once, the index records), against ``dd`` writing blocks of one
  appended episode's bytes the same way. Goal: ratio >= 0.6.

  Until this version the write figures timed the writing of a whole new dataset of
  ``--frame-episodes`` episodes (3 in ``--quick``, 6 otherwise), making its ``meta.json``, index,
  folders and data files included, against ``dd`` writing the same number of blocks to a file
  it had opened untimed: with so few episodes the one-off creation was a large part of the
  writer's time and of none of dd's, and the figure moved with it.
- ``sample_b32_per_s_warm`` / ``_cold`` (higher): batches of 32 per second from
  ``ExpertDataset.replay_buffer`` (stacks rebuilt from the frames), pages cached / dropped from
  the page cache (``posix_fadvise(DONTNEED)``) before each round, against a
  ``TensorDictReplayBuffer`` over an in-RAM ``LazyTensorStorage`` holding the same transitions
  with whole stacks. Goal (warm): ratio >= 0.9.
- ``disk_bytes_per_transition`` (lower): the frame dataset's files per transition, against the
  same episodes with every stack stored whole (``frame_keys=()``, the schema 1 layout). Goal:
  ratio <= 1/6.
- ``verify_mb_per_s_cold`` (higher): ``dataset.validate()`` of the frame dataset with its pages
  dropped, against ``dd if=<its frames file> of=/dev/null bs=8M`` with the pages dropped.

Usage: ``python benchmarks/bench_dataset.py [--quick] [--episodes 100000] [--appends 24]
[--repeats 5] [--threads 1] [--dir DIR]``
"""

from __future__ import annotations

import argparse
import gc
import os
import re
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import torch
from common import emit, figure, interleaved_times, note, setup_threads
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from hybrid_torchrl.data import ExpertDataset

BENCHMARK = "dataset"
MB = 10**6
BULK = 1_000
SMALL_EPISODES = 200


def small_episode(length: int, seed: int) -> TensorDict:
    """The issue's measurement: 4-float observations."""
    generator = torch.Generator().manual_seed(seed)
    observations = torch.randn(length + 1, 4, generator=generator)
    done = torch.zeros(length, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict(
        {
            "observation": observations[:-1],
            "action": torch.randint(0, 3, (length,), generator=generator),
            "next": {
                "observation": observations[1:],
                "reward": torch.randn(length, 1, generator=generator),
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros(length, 1, dtype=torch.bool),
            },
        },
        batch_size=[length],
    )


def frame_episode(length: int, seed: int) -> TensorDict:
    """A Gopher-shaped episode: stacks of 4 84x84 frames, one new frame a step."""
    generator = torch.Generator().manual_seed(seed)
    frames = torch.randint(0, 256, (length + 1, 84, 84), dtype=torch.uint8, generator=generator)
    padded = torch.cat([torch.zeros(3, 84, 84, dtype=torch.uint8), frames])
    stacks = padded.unfold(0, 4, 1).permute(0, 3, 1, 2).contiguous()
    state = torch.rand(length + 1, 100, generator=generator)
    done = torch.zeros(length, 1, dtype=torch.bool)
    done[-1] = True
    return TensorDict(
        {
            "observation": stacks[:-1],
            "state": state[:-1],
            "action": torch.randint(0, 8, (length,), generator=generator),
            "teacher_action_value": torch.randn(length, 8, generator=generator),
            "next": {
                "observation": stacks[1:],
                "state": state[1:],
                "reward": torch.rand(length, 1, generator=generator),
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros(length, 1, dtype=torch.bool),
            },
        },
        batch_size=[length],
    )


def transition_bytes(episode: TensorDict) -> int:
    """The bytes of an episode's tensors, as the caller hands them to ``add_episode``."""
    return sum(leaf.numel() * leaf.element_size() for leaf in episode.values(True, True))


def disk_bytes(folder: Path) -> int:
    return sum(file.stat().st_size for file in folder.rglob("*") if file.is_file())


def drop_cached_pages(folder_or_file: Path) -> None:
    """Evicts files' clean pages from the page cache (these files only, no other process's)."""
    files = [folder_or_file] if folder_or_file.is_file() else list(folder_or_file.rglob("*"))
    for file in files:
        if not file.is_file():
            continue
        fd = os.open(file, os.O_RDONLY)
        try:
            os.fsync(fd)
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)


def dd_seconds(arguments: list[str]) -> float:
    """Runs ``dd`` and returns the seconds it reports."""
    done = subprocess.run(["dd", *arguments], capture_output=True, text=True, check=True)
    match = re.search(r"copied, ([0-9.e+-]+) s", done.stderr)
    if match is None:
        raise RuntimeError(f"unexpected dd output: {done.stderr!r}")
    return float(match.group(1))


def write(folder: Path, episodes: list[TensorDict], **options: object) -> None:
    with ExpertDataset.writer(folder, source="rl_expert", env_id="Bench-v0", **options) as writer:
        for episode in episodes:
            writer.add_episode(episode)


class Scale:
    """Two datasets of small episodes, 200 and ``count`` episodes, kept open for commits."""

    def __init__(self, root: Path, count: int, length: int) -> None:
        self.episodes = [small_episode(length, seed) for seed in range(BULK)]
        self.paths = {"small": root / "scale_200", "large": root / f"scale_{count}"}
        started = time.perf_counter()
        with ExpertDataset.writer(self.paths["small"], source="rl_expert", env_id="Bench-v0") as w:
            w.add_episodes(self.episodes[:SMALL_EPISODES])
        with ExpertDataset.writer(self.paths["large"], source="rl_expert", env_id="Bench-v0") as w:
            for _ in range(count // BULK):
                w.add_episodes(self.episodes)
            w.add_episodes(self.episodes[: count % BULK])
        note(f"filled {count} episodes of {length} steps in {time.perf_counter() - started:.1f} s")
        self.writers = {
            name: ExpertDataset.writer(path, source="rl_expert", env_id="Bench-v0", verify=False)
            for name, path in self.paths.items()
        }
        self.turn = 0

    def commit(self, name: str) -> None:
        self.turn += 1
        self.writers[name].add_episode(self.episodes[self.turn % BULK])

    def open(self, name: str) -> None:
        ExpertDataset.open(self.paths[name], verify=False)

    def close(self) -> None:
        for writer in self.writers.values():
            writer.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="less data and fewer repeats")
    parser.add_argument("--episodes", type=int, default=None, help="episodes of the large dataset")
    parser.add_argument("--small-length", type=int, default=50)
    parser.add_argument("--frame-episodes", type=int, default=None)
    parser.add_argument("--frame-length", type=int, default=None)
    parser.add_argument(
        "--appends", type=int, default=None, help="timed frame-episode appends per write round"
    )
    parser.add_argument("--draws", type=int, default=None, help="batches per sampling round")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--dir", type=Path, default=None, help="parent of the scratch folder")
    args = parser.parse_args(argv)
    count = args.episodes or (10_000 if args.quick else 100_000)
    frame_episodes = args.frame_episodes or (3 if args.quick else 6)
    frame_length = args.frame_length or (300 if args.quick else 1000)
    appends = args.appends or (12 if args.quick else 24)
    repeats = args.repeats or (3 if args.quick else 5)
    draws = args.draws or (50 if args.quick else 200)
    if count < SMALL_EPISODES:
        parser.error(f"--episodes must be >= {SMALL_EPISODES}, got {count}")
    if min(frame_episodes, frame_length, appends, repeats, draws, args.small_length) < 1:
        parser.error("--frame-episodes, --frame-length, --appends, --repeats, --draws must be >= 1")
    if args.dir is not None and not args.dir.is_dir():
        parser.error(f"--dir {args.dir} is not an existing folder")

    setup_threads(args.threads)
    root = Path(tempfile.mkdtemp(prefix="bench_dataset_", dir=args.dir))
    note(f"scratch folder {root}; median of {repeats} rounds after 1 warm-up")
    figures = []
    try:
        # -- scale: commit and open against the episode count --------------------------------------
        scale = Scale(root, count, args.small_length)
        commits = 20
        times = interleaved_times(
            {
                "small": lambda: [scale.commit("small") for _ in range(commits)],
                "large": lambda: [scale.commit("large") for _ in range(commits)],
            },
            repeats=repeats,
        )
        figures.append(
            figure(
                BENCHMARK,
                f"commit_ms_at_{count}_episodes",
                times["large"] / commits * 1e3,
                f"commit at {SMALL_EPISODES} episodes, ms (lower is better)",
                times["small"] / commits * 1e3,
            )
        )
        scale.close()
        times = interleaved_times(
            {"small": lambda: scale.open("small"), "large": lambda: scale.open("large")},
            repeats=repeats,
        )
        figures.append(
            figure(
                BENCHMARK,
                f"open_ms_at_{count}_episodes",
                times["large"] * 1e3,
                f"open at {SMALL_EPISODES} episodes, ms (lower is better)",
                times["small"] * 1e3,
            )
        )
        shutil.rmtree(scale.paths["large"])

        # -- Gopher frame episodes: steady-state write speed against dd -------------------------------
        episodes = [frame_episode(frame_length, seed) for seed in range(frame_episodes)]
        transitions = frame_episodes * frame_length
        written = root / "written"
        write(written, episodes)
        on_disk = disk_bytes(written)
        # The appended episodes, in turn: all of one length, so every one adds as many bytes.
        appended = [episodes[number % frame_episodes] for number in range(appends)]
        logical_block = transition_bytes(appended[0])
        appends_folder = root / "appends"
        dd_file = root / "dd.bin"

        def append_round() -> tuple[float, int]:
            """Seconds of the timed appends to a new dataset, and the bytes they added."""
            shutil.rmtree(appends_folder, ignore_errors=True)
            with ExpertDataset.writer(appends_folder, source="rl_expert", env_id="Bench-v0") as w:
                # Creates the dataset's files and fixes their layout: not timed.
                w.add_episode(episodes[0])
                before = disk_bytes(appends_folder)
                start = time.perf_counter()
                for episode in appended:
                    w.add_episode(episode)
                elapsed = time.perf_counter() - start
            added = disk_bytes(appends_folder) - before
            shutil.rmtree(appends_folder)
            return elapsed, added

        def dd_round(block_size: int) -> float:
            dd_file.unlink(missing_ok=True)
            seconds = dd_seconds(
                [
                    "if=/dev/zero",
                    f"of={dd_file}",
                    f"bs={block_size}",
                    f"count={appends}",
                    "oflag=dsync",
                ]
            )
            dd_file.unlink()
            return seconds

        # A first writer round gives the bytes an append adds; then dd and the writer alternate,
        # the first round of each a warm-up.
        _, added = append_round()
        block = added // appends
        dd_runs: list[float] = []
        dd_logical_runs: list[float] = []
        writer_runs: list[float] = []
        for round_index in range(repeats + 1):
            dd_times = [dd_round(block), dd_round(logical_block)]
            elapsed, added = append_round()
            if added != block * appends:
                raise RuntimeError(
                    f"appends added {added} bytes, the first round {block * appends}"
                )
            if round_index:
                dd_runs.append(dd_times[0])
                dd_logical_runs.append(dd_times[1])
                writer_runs.append(elapsed)
        writer_seconds = statistics.median(writer_runs)
        note(
            f"{appends} appends of {frame_length}-step frame episodes a round, "
            f"{logical_block / MB:.1f} MB of transitions and {block / MB:.2f} MB on disk each: "
            f"{1e3 * writer_seconds / appends:.1f} ms per add_episode, dd "
            f"{1e3 * statistics.median(dd_runs) / appends:.1f} ms per block of the on-disk bytes "
            f"(writer runs {', '.join(f'{1e3 * t / appends:.1f}' for t in writer_runs)}; dd "
            f"{', '.join(f'{1e3 * t / appends:.1f}' for t in dd_runs)}); checksums "
            f"{ExpertDataset.open(written, verify=False).metadata['checksum_algorithm']}"
        )
        figures.append(
            figure(
                BENCHMARK,
                "write_mb_per_s",
                logical_block * appends / writer_seconds / MB,
                "dd of the transitions' bytes, one episode per block, oflag=dsync, MB/s",
                logical_block * appends / statistics.median(dd_logical_runs) / MB,
            )
        )
        figures.append(
            figure(
                BENCHMARK,
                "write_mb_per_s_on_disk",
                block * appends / writer_seconds / MB,
                "dd of the same bytes, one episode per block, oflag=dsync, MB/s",
                block * appends / statistics.median(dd_runs) / MB,
            )
        )

        # -- disk use per transition ----------------------------------------------------------------
        whole = root / "whole"
        write(whole, episodes, frame_keys=())
        figures.append(
            figure(
                BENCHMARK,
                "disk_bytes_per_transition",
                on_disk / transitions,
                "whole stacks (frame_keys=(), the schema 1 layout), bytes (lower is better)",
                disk_bytes(whole) / transitions,
            )
        )
        shutil.rmtree(whole)

        # -- sampling against an in-RAM storage -----------------------------------------------------
        in_ram = TensorDictReplayBuffer(
            storage=LazyTensorStorage(transitions),
            batch_size=32,
            generator=torch.Generator().manual_seed(0),
        )
        in_ram.extend(torch.cat(episodes, 0))
        state: dict[str, object] = {}

        def reopen(cold: bool) -> None:
            state.clear()
            gc.collect()
            if cold:
                drop_cached_pages(written)
            dataset = ExpertDataset.open(written, verify=False)
            state["buffer"] = dataset.replay_buffer(32, generator=torch.Generator().manual_seed(0))

        def sample_ours() -> None:
            buffer = state["buffer"]
            for _ in range(draws):
                buffer.sample()  # type: ignore[attr-defined]

        def sample_ram() -> None:
            for _ in range(draws):
                in_ram.sample()

        for cold in (False, True):
            label = "cold" if cold else "warm"
            times = interleaved_times(
                {"ram": sample_ram, "ours": sample_ours},
                repeats=repeats,
                setups={"ours": lambda cold=cold: reopen(cold)},
            )
            figures.append(
                figure(
                    BENCHMARK,
                    f"sample_b32_per_s_{label}",
                    draws / times["ours"],
                    "TensorDictReplayBuffer over an in-RAM LazyTensorStorage, batches/s",
                    draws / times["ram"],
                )
            )
        state.clear()
        gc.collect()

        # -- verification against dd reading ---------------------------------------------------------
        frames_file = written / "data" / "observation.frames"
        verify_runs, dd_read_runs = [], []
        for round_index in range(repeats + 1):
            drop_cached_pages(written)
            start = time.perf_counter()
            ExpertDataset.open(written, verify=True)
            elapsed = time.perf_counter() - start
            drop_cached_pages(frames_file)
            dd_read = dd_seconds([f"if={frames_file}", "of=/dev/null", "bs=8M"])
            if round_index:
                verify_runs.append(elapsed)
                dd_read_runs.append(dd_read)
        figures.append(
            figure(
                BENCHMARK,
                "verify_mb_per_s_cold",
                on_disk / statistics.median(verify_runs) / MB,
                "dd read of the frames file, pages dropped, bs=8M, MB/s",
                frames_file.stat().st_size / statistics.median(dd_read_runs) / MB,
            )
        )
    finally:
        shutil.rmtree(root, ignore_errors=True)
    emit(figures)


if __name__ == "__main__":
    main()
