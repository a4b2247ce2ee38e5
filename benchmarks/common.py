"""Shared parts of the benchmark scripts: thread setup, interleaved timing, JSON figures.

Every script measures the project's way and a baseline in the same run, interleaved (baseline,
candidate, baseline, candidate, ...) so that a burst of load from other processes hits both,
drops the warm-up rounds, and reports medians. It ends by printing one JSON object per figure::

    {"benchmark": ..., "metric": ..., "value": ..., "baseline": ..., "baseline_value": ...,
     "ratio": ...}

with ``ratio = value / baseline_value``. Other lines it prints start with ``#``.
"""

from __future__ import annotations

import cProfile
import io
import json
import math
import os
import platform
import pstats
import statistics
import time
from collections.abc import Callable, Mapping

import torch

CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}


def setup_threads(threads: int) -> int:
    """Sets torch's intra-op threads (``threads >= 1``), prints the setting and returns it."""
    if threads < 1:
        raise ValueError(f"--threads must be >= 1, got {threads}")
    torch.set_num_threads(threads)
    note(
        f"torch threads: {torch.get_num_threads()} (interop {torch.get_num_interop_threads()}), "
        f"cpus: {os.cpu_count()}, load average: {_load_average()}, torch {torch.__version__}, "
        f"python {platform.python_version()}"
    )
    return torch.get_num_threads()


def note(text: str) -> None:
    """Prints an informational line (``# text``), kept apart from the JSON figures."""
    print(f"# {text}", flush=True)


def interleaved_times(
    runs: Mapping[str, Callable[[], object]],
    *,
    repeats: int,
    warmup: int = 1,
    setups: Mapping[str, Callable[[], object]] | None = None,
    clock: str = "wall",
) -> dict[str, float]:
    """Median time of each callable, calling them in turn ``warmup + repeats`` times.

    Args:
        runs: name -> a callable doing one measured unit of work.
        repeats: measured rounds (>= 1); the median is over these.
        warmup: rounds run first and not measured.
        setups: name -> a callable run, untimed, before each call of that name's run.
        clock: ``"wall"`` (``time.perf_counter``) or ``"cpu"`` (``time.process_time``: the CPU
            time of this process, all its threads; on a machine shared with busy processes it
            leaves out the time spent waiting for a core, so single-threaded work compares more
            steadily).

    Returns:
        name -> median seconds per call.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if clock not in CLOCKS:
        raise ValueError(f"clock must be one of {sorted(CLOCKS)}, got {clock!r}")
    timer = CLOCKS[clock]
    setups = setups or {}
    times: dict[str, list[float]] = {name: [] for name in runs}
    for round_index in range(warmup + repeats):
        for name, run in runs.items():
            if name in setups:
                setups[name]()
            start = timer()
            run()
            elapsed = timer() - start
            if round_index >= warmup:
                times[name].append(elapsed)
    return {name: statistics.median(values) for name, values in times.items()}


def profile(title: str, run: Callable[[], object], *, top: int = 12, sort: str = "tottime") -> None:
    """Runs ``run`` once under cProfile and prints its ``top`` functions as ``#`` lines.

    Call it after a warm-up call, so that first-call costs do not dominate.
    """
    profiler = cProfile.Profile()
    profiler.enable()
    run()
    profiler.disable()
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats(sort).print_stats(top)
    note(f"profile of {title}, sorted by {sort}:")
    for line in text.getvalue().splitlines():
        if line.strip():
            note("  " + line.rstrip())


def figure(
    benchmark: str,
    metric: str,
    value: float,
    baseline: str,
    baseline_value: float,
) -> dict[str, object]:
    """Builds one figure; ``ratio`` is ``value / baseline_value`` (None if the baseline is 0)."""
    ratio = value / baseline_value if baseline_value else None
    return {
        "benchmark": benchmark,
        "metric": metric,
        "value": _round(value),
        "baseline": baseline,
        "baseline_value": _round(baseline_value),
        "ratio": None if ratio is None else _round(ratio),
    }


def emit(figures: list[dict[str, object]]) -> None:
    """Prints the figures, one JSON object per line (the scripts' last output)."""
    for item in figures:
        print(json.dumps(item), flush=True)


def _round(value: float) -> float:
    if value == 0 or not math.isfinite(value):
        return value
    # Four significant digits: more would only print noise.
    digits = 3 - int(math.floor(math.log10(abs(value))))
    return round(value, max(digits, 0))


def _load_average() -> str:
    try:
        return " ".join(f"{value:.2f}" for value in os.getloadavg())
    except OSError:
        return "unknown"
