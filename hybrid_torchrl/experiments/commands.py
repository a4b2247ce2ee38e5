"""The reproduction commands: ``reproduce``, ``evaluate``, ``sweep`` and ``deviations``.

``reproduce`` and ``sweep`` take ``--seeds 0,1,2`` to run one chain per seed (in parallel with
``--max-parallel``, on this machine or a Ray cluster with ``--backend``) and write the combined
table with its intervals (:mod:`hybrid_torchrl.experiments.seeds`).
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from hybrid_torchrl.experiments.chain import open_run, run_chain
from hybrid_torchrl.experiments.config import PROFILES, config_deviations, load_config
from hybrid_torchrl.experiments.deviations import deviations_table
from hybrid_torchrl.experiments.evaluate import evaluate_run
from hybrid_torchrl.experiments.layout import RunLayout
from hybrid_torchrl.experiments.seeds import BACKENDS, parse_seeds, run_seeds
from hybrid_torchrl.experiments.sweep import X_LABELS, parse_alphas, run_sweep
from hybrid_torchrl.experiments.tasks import TASKS, make_task

__all__ = ["register_deviations", "register_evaluate", "register_reproduce", "register_sweep"]


def default_run_dir(env: str) -> Path:
    return Path(f"runs/{env}-{time.strftime('%Y%m%d-%H%M%S')}")


def _common_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("env", choices=sorted(TASKS))
    parser.add_argument("--profile", default="cpu", choices=PROFILES)
    parser.add_argument(
        "--human", metavar="PATH", help="a dataset recorded by `play` (source human)"
    )
    parser.add_argument(
        "--run-dir",
        metavar="DIR",
        help="default: runs/<env>-<timestamp>; with --seeds, the parent of seed_<s>/",
    )
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    parser.add_argument(
        "--seeds",
        metavar="LIST",
        help="comma-separated seeds: one run each under the run folder, then a combined table",
    )
    parser.add_argument(
        "--backend", default="local", choices=BACKENDS, help="where the seeds run (--seeds)"
    )
    parser.add_argument(
        "--max-parallel", type=int, default=1, metavar="N", help="seeds at once (--seeds)"
    )
    parser.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="N",
        help="restarts of a seed whose process or worker died (--seeds)",
    )
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")


def register_reproduce(subparsers: argparse._SubParsersAction) -> None:
    """Adds the ``reproduce`` command."""
    parser = subparsers.add_parser(
        "reproduce",
        help="run the paper's whole chain for one environment",
        description="Runs (or resumes) the whole chain into one run folder and writes report.md, "
        "results.csv and charts. Extra KEY=VALUE arguments override the config.",
    )
    _common_arguments(parser)
    parser.set_defaults(func=_reproduce)


def _seeds(args: argparse.Namespace, run_dir: Path, **sweep: object) -> int:
    """``--seeds``: one chain per seed under ``run_dir``, then the combined table."""
    started = time.monotonic()
    layout = run_seeds(
        args.env,
        args.profile,
        parse_seeds(args.seeds),
        run_dir,
        overrides=args.overrides,
        human=args.human,
        backend=args.backend,
        max_parallel=args.max_parallel,
        retries=args.retries,
        **sweep,
    )
    print(f"[{args.command}] seeds {args.seeds} done in {time.monotonic() - started:.0f} s")
    print(layout.report_file.read_text())
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(args.env)
    if args.seeds is not None:
        return _seeds(args, run_dir)
    started = time.monotonic()
    config = load_config(args.env, args.profile, args.overrides)
    path = run_chain(
        make_task(config),
        config,
        run_dir,
        human_dataset=args.human,
        progress=not args.no_progress,
    )
    print(f"[{args.env}] done in {time.monotonic() - started:.0f} s: {path / 'report.md'}")
    print((path / "report.md").read_text().split("## Settings")[0])
    return 0


def register_evaluate(subparsers: argparse._SubParsersAction) -> None:
    """Adds the ``evaluate`` command."""
    parser = subparsers.add_parser(
        "evaluate",
        help="play N episodes per agent of a run and write its results table",
        description="Plays every agent of a finished (or resumed) run for N episodes and rewrites "
        "results.csv and report.md. Training stages are never redone. Works for every env.",
    )
    parser.add_argument("run", metavar="RUN", help="a run folder made by `reproduce`")
    parser.add_argument(
        "--episodes",
        type=int,
        default=None,
        help="episodes per agent (default: the run's evaluation.episodes)",
    )
    parser.add_argument("--no-progress", action="store_true")
    parser.set_defaults(func=_evaluate)


def _evaluate(args: argparse.Namespace) -> int:
    layout = evaluate_run(args.run, episodes=args.episodes, progress=not args.no_progress)
    print(layout.report_file.read_text().split("## Settings")[0])
    return 0


def register_sweep(subparsers: argparse._SubParsersAction) -> None:
    """Adds the ``sweep`` command."""
    parser = subparsers.add_parser(
        "sweep",
        help="one student per alpha: score against human-likeness (Pareto chart)",
        description="Runs (or resumes) the base run of `reproduce` in the run folder, then trains "
        "and evaluates one student per alpha and writes RUN/sweep/sweep.csv and pareto.png. "
        "Finished alphas are skipped. Extra KEY=VALUE arguments override the config, as for "
        "`reproduce` (they must match the base run's).",
    )
    parser.add_argument(
        "--alpha", required=True, metavar="LIST", help="comma-separated alphas in [0, 1]"
    )
    parser.add_argument(
        "--x",
        dest="x_metric",
        default="identified_as_human_pct",
        choices=sorted(X_LABELS),
        help="human-likeness on the chart's x axis (default: identified_as_human_pct; "
        "human_agreement: discrete games only)",
    )
    _common_arguments(parser)
    parser.set_defaults(func=_sweep)


def _sweep(args: argparse.Namespace) -> int:
    alphas = parse_alphas(args.alpha)  # before any work: a typo fails at once
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(args.env)
    if args.seeds is not None:
        return _seeds(args, run_dir, alphas=alphas, x_metric=args.x_metric)
    started = time.monotonic()
    config = load_config(args.env, args.profile, args.overrides)
    human = args.human
    if human is None and RunLayout(run_dir).dataset("human").exists():
        human = RunLayout(run_dir).dataset("human")  # a run started with --human keeps it
    run = open_run(
        make_task(config), config, run_dir, human_dataset=human, progress=not args.no_progress
    )
    rows = run_sweep(run, alphas, x_metric=args.x_metric)
    print(f"[sweep] done in {time.monotonic() - started:.0f} s: {run.layout.sweep_dir}")
    mean, std = run.task.report.score
    print(f"| alpha | {mean} | {std} | {args.x_metric} | pareto |")
    for row in rows:
        x = row[args.x_metric]
        print(
            f"| {row['alpha']:g} | {row[mean]:.2f} | {row[std]:.2f} | "
            f"{'–' if x is None or math.isnan(x) else f'{x:.3g}'} | "
            f"{'yes' if row['pareto_optimal'] else 'no'} |"
        )
    return 0


def register_deviations(subparsers: argparse._SubParsersAction) -> None:
    """Adds the ``deviations`` command."""
    parser = subparsers.add_parser(
        "deviations",
        help="list where a profile departs from the paper, or fills a gap it leaves",
        description="Prints the deviations table of a profile (with KEY=VALUE overrides): every "
        "setting that differs from the paper or that the paper leaves open, with why. Every "
        "report carries the same table.",
    )
    parser.add_argument("env", choices=sorted(TASKS))
    parser.add_argument("--profile", default="cpu", choices=PROFILES)
    parser.add_argument("overrides", nargs="*", metavar="KEY=VALUE")
    parser.set_defaults(func=_deviations)


def _deviations(args: argparse.Namespace) -> int:
    config = load_config(args.env, args.profile, args.overrides)
    print("\n".join(deviations_table(config_deviations(args.env, config))))
    return 0
