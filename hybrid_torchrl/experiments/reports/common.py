"""The pieces every run report is made of, shared by the game report (Apple, Gopher), the
driving report (TORCS) and the sweep: number formatting, CSV and Markdown tables, the data-source
banner, the stage timings and the charts' common parts."""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.experiments.run import Run

MISSING = "–"


def agent_episodes(
    run: Run, agent: str, human: ExpertDataset, *, verify: bool = True
) -> ExpertDataset:
    """An agent's evaluation episodes; a person's are their recording (it has no rollouts).
    ``verify=False`` for rollouts this report has already opened verified."""
    if agent == "human":
        return human
    return ExpertDataset.open(run.layout.rollouts(agent), verify=verify)


def format_value(value: Any, missing: str = MISSING) -> str:
    """Four significant digits below 1, two decimals above; ``missing`` for ``None``."""
    if value is None:
        return missing
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1 else f"{value:.2f}"
    return str(value)


def format_interval(value: Any, low: Any, high: Any) -> str:
    """``value [low, high]`` in :func:`format_value`'s format; ``missing`` without a value."""
    if value is None:
        return MISSING
    return f"{format_value(value)} [{format_value(low)}, {format_value(high)}]"


def write_results_csv(
    path: Path, rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None
) -> None:
    """Writes ``rows`` as CSV (empty cell for ``None``), columns in ``columns`` order."""
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(columns or rows[0].keys()))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: format_value(v, missing="") for k, v in row.items()})


def markdown_table(
    rows: Sequence[dict[str, Any]], columns: Sequence[str], header: Sequence[str]
) -> list[str]:
    """The lines of a Markdown table of ``rows``' ``columns`` under ``header``."""
    if len(columns) != len(header):
        raise ValueError(f"{len(columns)} columns but {len(header)} header cells: {list(header)}")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(format_value(row[c]) for c in columns) + " |" for row in rows]
    return lines


def source_banner(human_label: str, play_command: str, person_note: str = "") -> list[str]:
    """Says where the human rows come from; scripted stand-ins are never passed off as people."""
    if human_label == "human_proxy":
        return [
            "**The human rows are scripted human-proxy data (`human_proxy`), not human play.** "
            f"Pass `--human PATH` with a dataset recorded by `{play_command}` to use a person's "
            "play.",
            "",
        ]
    return [
        "The human rows come from a dataset recorded from a person at the keyboard (`human`)"
        + (f"; {person_note}" if person_note else "")
        + ".",
        "",
    ]


def timings_section(ledger_file: Path) -> list[str]:
    """A table of the seconds each stage took, from a run's ledger (if any)."""
    stages = json.loads(ledger_file.read_text()) if ledger_file.exists() else {}
    if not stages:
        return []
    lines = ["## Timings", "", "| stage | seconds |", "|---|---|"]
    lines += [f"| {name} | {facts.get('seconds', MISSING)} |" for name, facts in stages.items()]
    return [*lines, ""]


def read_scalar_csv(path: Path | None) -> tuple[list[float], list[float]]:
    """``(steps, values)`` from a torchrl CSV-logger scalar file; empty if there is none."""
    steps: list[float] = []
    values: list[float] = []
    if path is None or not path.exists():
        return steps, values
    for line in path.read_text().splitlines():
        parts = line.split(",")
        try:
            steps.append(float(parts[0]))
            values.append(float(parts[1]))
        except (ValueError, IndexError):
            continue  # a header or a line cut short by a killed run
    return steps, values


def pyplot() -> Any:
    """matplotlib's pyplot on the file-only Agg backend (runs have no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def bar_chart(
    path: Path,
    rows: Sequence[dict[str, Any]],
    *,
    mean: str,
    std: str,
    ylabel: str,
    title: str,
) -> str:
    """A bar per agent of ``row[mean]`` with ``row[std]`` error bars, saved at ``path``;
    returns the file name."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(
        [r["agent"] for r in rows], [r[mean] for r in rows], yerr=[r[std] for r in rows], capsize=4
    )
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path).name


def curve_chart(
    path: Path,
    curves: Sequence[tuple[str, list[float], list[float]]],
    *,
    xlabel: str,
    ylabel: str,
    title: str,
) -> str | None:
    """Lines of ``(label, xs, ys)`` saved at ``path``; ``None`` (and no file) if all are empty."""
    curves = [c for c in curves if c[1]]
    if not curves:
        return None
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    for label, xs, ys in curves:
        ax.plot(xs, ys, marker="o" if len(xs) < 30 else None, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if len(curves) > 1 or curves[0][0]:
        ax.legend()
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return Path(path).name
