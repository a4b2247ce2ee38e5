"""``hybrid-torchrl bench``: runs the benchmark scripts and tabulates their figures.

Each ``benchmarks/bench_<name>.py`` script at the repository root runs in its own Python process
(``sys.executable``) and prints one JSON figure per line (see ``benchmarks/common.py``) plus
``#`` notes (thread counts, goals, profiles). Every such script accepts ``--quick`` for a short
run. This command collects them into ``bench.csv``
(columns ``benchmark,metric,value,baseline,ratio``) and ``bench.md`` (a table, then each
script's notes) in the current folder or ``--out``.

The scripts live in the source checkout, beside the package; an installed wheel has no
``benchmarks/`` folder, so there the command says so and ``--benchmarks DIR`` names one.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import hybrid_torchrl

BENCHMARKS_DIR = Path(hybrid_torchrl.__file__).resolve().parents[1] / "benchmarks"
"""Where a source checkout keeps the scripts: ``benchmarks/`` beside the package folder."""
SCRIPT_PREFIX = "bench_"
FIGURE_KEYS = ("benchmark", "metric", "value", "baseline", "baseline_value", "ratio")
CSV_COLUMNS = ("benchmark", "metric", "value", "baseline", "ratio")


@dataclass
class ScriptResult:
    """What one benchmark script printed."""

    name: str
    returncode: int
    seconds: float
    figures: list[dict[str, Any]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    stderr_tail: str = ""


def available_benchmarks(folder: str | Path | None = None) -> dict[str, Path]:
    """``name -> script`` for every ``bench_<name>.py`` in ``folder``, sorted by name.

    Args:
        folder: the scripts' folder; None for the source checkout's (:data:`BENCHMARKS_DIR`).

    Raises:
        FileNotFoundError: naming the folder looked at, when it is missing or holds no
            ``bench_*.py`` script.
    """
    if folder is None:
        folder = BENCHMARKS_DIR
        hint = (
            "`hybrid-torchrl bench` runs the benchmark scripts of a source checkout of "
            "hybrid-torchrl, which an installed wheel does not include: run it from a checkout "
            "(pip install -e .), or pass --benchmarks DIR"
        )
    else:
        folder = Path(folder)
        hint = "--benchmarks must name a folder of bench_<name>.py scripts"
    if not folder.is_dir():
        raise FileNotFoundError(f"no benchmarks folder at {folder}: {hint}")
    scripts = sorted(folder.glob(f"{SCRIPT_PREFIX}*.py"))
    if not scripts:
        raise FileNotFoundError(f"no {SCRIPT_PREFIX}*.py script in {folder}: {hint}")
    return {script.stem[len(SCRIPT_PREFIX) :]: script for script in scripts}


def select_benchmarks(names: list[str], available: dict[str, Path]) -> dict[str, Path]:
    """The scripts for ``names`` (all when empty); ``bench_apple_env`` and ``apple_env`` both work.

    Raises:
        ValueError: naming the unknown names and listing the available ones.
    """
    if not names:
        return dict(available)
    chosen, unknown = {}, []
    for raw in names:
        name = raw.removesuffix(".py").removeprefix(SCRIPT_PREFIX)
        if name in available:
            chosen[name] = available[name]
        else:
            unknown.append(raw)
    if unknown:
        raise ValueError(
            f"unknown benchmark(s) {', '.join(map(repr, unknown))}; available: "
            f"{', '.join(available) or '(none)'}"
        )
    return chosen


def parse_output(stdout: str) -> tuple[list[dict[str, Any]], list[str]]:
    """Splits a script's output into its JSON figures and its ``#`` notes.

    Raises:
        ValueError: for a JSON line that is not a figure with the six expected keys.
    """
    figures, notes = [], []
    for line in stdout.splitlines():
        line = line.strip()
        if line.startswith("{"):
            item = json.loads(line)
            missing = [key for key in FIGURE_KEYS if key not in item]
            if missing:
                raise ValueError(f"benchmark figure {line!r} lacks the keys {missing}")
            figures.append(item)
        elif line.startswith("#"):
            notes.append(line.lstrip("# ").rstrip())
    return figures, notes


def run_script(
    name: str, script: Path, *, quick: bool, extra_args: list[str], timeout: float | None
) -> ScriptResult:
    """Runs one script in a subprocess and collects its figures and notes.

    The script runs in a session of its own, its output goes to files rather than pipes, and
    whatever it leaves running when it ends (a collector's worker, say) is killed: a child that
    outlives the script can neither hold ``bench`` waiting on a pipe nor keep a core busy during
    the next script's timings. A script that runs past ``timeout`` gets SIGABRT, with Python's
    faulthandler on (``PYTHONFAULTHANDLER``), so that its stderr ends with every thread's stack
    at the moment it was stopped, then SIGKILL.
    """
    command = [sys.executable, str(script), *(["--quick"] if quick else []), *extra_args]
    print(f"[bench] {name}: {shlex.join(command)}", file=sys.stderr, flush=True)
    start = time.monotonic()
    with tempfile.TemporaryFile("w+") as stdout, tempfile.TemporaryFile("w+") as stderr:
        process = subprocess.Popen(
            command,
            cwd=script.parent,
            stdin=subprocess.DEVNULL,
            stdout=stdout,
            stderr=stderr,
            text=True,
            start_new_session=True,
            env={**os.environ, "PYTHONFAULTHANDLER": "1"},
        )
        try:
            returncode = process.wait(timeout=timeout)
            problem = ""
        except subprocess.TimeoutExpired:
            _signal_group(process.pid, signal.SIGABRT)
            with contextlib.suppress(subprocess.TimeoutExpired):
                process.wait(timeout=10)
            returncode, problem = -1, f"timed out after {timeout} s"
        leftovers = [
            pid for pid in _signal_group(process.pid, signal.SIGKILL) if pid != process.pid
        ]
        process.wait()
        stdout.seek(0)
        stderr.seek(0)
        out, err = stdout.read(), stderr.read()
    figures, notes = parse_output(out)
    if leftovers and not problem:
        notes.append(f"bench killed processes the script left running when it ended: {leftovers}")
    lines = err.strip().splitlines()
    stderr_tail = "\n".join(lines[-(80 if problem else 15) :])
    if problem:
        stderr_tail = f"{problem}\n{stderr_tail}"
    if quick and "unrecognized arguments: --quick" in err:
        stderr_tail = (
            f"{script.name} has no --quick flag; every benchmarks/bench_*.py script must accept "
            f"--quick (a short run) for `hybrid-torchrl bench --quick`\n{stderr_tail}"
        )
    return ScriptResult(name, returncode, time.monotonic() - start, figures, notes, stderr_tail)


def _signal_group(group: int, signum: int) -> list[int]:
    """Sends ``signum`` to every process of process group ``group`` that has not exited (a
    zombie has nothing left to stop) and returns their pids, read from ``/proc/<pid>/stat``."""
    signalled = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            # "pid (comm) state ppid pgrp ...": comm may hold spaces and parentheses
            state, _, pgrp = stat.read_text().rsplit(")", 1)[1].split()[:3]
        except (OSError, IndexError, ValueError):
            continue  # the process ended while being read
        if int(pgrp) != group or state == "Z":
            continue
        with contextlib.suppress(ProcessLookupError):
            os.kill(int(stat.parent.name), signum)
            signalled.append(int(stat.parent.name))
    return sorted(signalled)


def write_csv(path: Path, results: list[ScriptResult]) -> None:
    with open(path, "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(CSV_COLUMNS)
        for result in results:
            for item in result.figures:
                writer.writerow([_cell(item[key]) for key in CSV_COLUMNS])


def write_markdown(path: Path, results: list[ScriptResult], *, quick: bool) -> None:
    lines = [
        "# Benchmarks",
        "",
        f"{'Quick run' if quick else 'Full run'} of {len(results)} script(s) on "
        f"{time.strftime('%Y-%m-%d %H:%M:%S %Z')}. `ratio` = value / baseline value; higher is "
        "better for every figure (see each script's docstring).",
        "",
        "| benchmark | metric | value | baseline | baseline value | ratio |",
        "| --- | --- | ---: | --- | ---: | ---: |",
    ]
    for result in results:
        for item in result.figures:
            cells = [_cell(item[key]) for key in FIGURE_KEYS]
            lines.append("| " + " | ".join(cell.replace("|", "\\|") for cell in cells) + " |")
    for result in results:
        status = "ok" if result.returncode == 0 else f"FAILED (exit {result.returncode})"
        lines += ["", f"## {result.name} ({status}, {result.seconds:.0f} s)", ""]
        lines += [f"    {note}" for note in result.notes] or ["(no notes)"]
        if result.returncode != 0 and result.stderr_tail:
            lines += ["", "stderr (last lines):", ""]
            lines += [f"    {line}" for line in result.stderr_tail.splitlines()]
    path.write_text("\n".join(lines) + "\n")


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def run(args: argparse.Namespace) -> int:
    available = available_benchmarks(getattr(args, "benchmarks", None))
    chosen = select_benchmarks(list(args.names), available)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} exists and is not a folder")
    if args.timeout is not None and args.timeout <= 0:
        raise ValueError(f"--timeout must be > 0 seconds, got {args.timeout}")
    extra = shlex.split(args.script_args) if args.script_args else []
    results = [
        run_script(name, script, quick=args.quick, extra_args=extra, timeout=args.timeout)
        for name, script in chosen.items()
    ]
    out.mkdir(parents=True, exist_ok=True)
    write_csv(out / "bench.csv", results)
    write_markdown(out / "bench.md", results, quick=args.quick)
    for result in results:
        print(f"[bench] {result.name}: {len(result.figures)} figures in {result.seconds:.0f} s")
    print(f"[bench] wrote {out / 'bench.csv'} and {out / 'bench.md'}")
    failed = [result for result in results if result.returncode != 0]
    for result in failed:
        print(
            f"hybrid-torchrl bench: {result.name} failed (exit {result.returncode}):\n"
            f"{result.stderr_tail}",
            file=sys.stderr,
        )
    return 1 if failed else 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Adds the ``bench`` sub-command."""
    try:
        names = ", ".join(available_benchmarks())
    except FileNotFoundError:
        names = f"none here (no benchmarks folder at {BENCHMARKS_DIR}; see --benchmarks)"
    parser = subparsers.add_parser(
        "bench",
        help="run the benchmark scripts and write bench.md and bench.csv",
        description=f"Runs benchmarks/bench_<NAME>.py scripts. Available: {names}.",
    )
    parser.add_argument("names", nargs="*", metavar="NAME", help="benchmarks to run (all if none)")
    parser.add_argument("--quick", action="store_true", help="pass --quick: a short run")
    parser.add_argument("--out", default=".", help="folder for bench.md and bench.csv")
    parser.add_argument(
        "--benchmarks",
        default=None,
        metavar="DIR",
        help="folder of bench_<NAME>.py scripts (default: benchmarks/ of this source checkout)",
    )
    parser.add_argument(
        "--script-args",
        default="",
        metavar="ARGS",
        help="extra arguments for every script, as one string: --script-args='--repeats 1'",
    )
    parser.add_argument(
        "--timeout", type=float, default=None, help="seconds allowed to each script"
    )
    parser.set_defaults(func=run)
