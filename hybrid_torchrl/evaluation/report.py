"""The results table of a reproduction run: ``results.csv``, ``report.md`` and charts.

Columns follow the paper's Tables V and VI (Max, Min, Average, Std of the score over the
evaluation episodes) plus each agent's top-1 agreement with the held-out human(-proxy) test
actions and two behaviour statistics against the human(-proxy) data.
"""

from __future__ import annotations

import csv
import json
import platform
import statistics
from pathlib import Path
from typing import Any

import torch

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.evaluation.metrics import (
    action_change_rate,
    action_histogram_jsd,
    top1_agreement,
)

COLUMNS = (
    "agent",
    "episodes",
    "max",
    "min",
    "average",
    "std",
    "human_agreement",
    "action_jsd_to_human",
    "action_change_rate",
)


def score_row(agent: str, scores: list[float]) -> dict[str, Any]:
    """Max, min, average and (sample) std of an agent's episode scores."""
    if not scores:
        raise ValueError(f"agent {agent!r} has no evaluation episodes")
    return {
        "agent": agent,
        "episodes": len(scores),
        "max": max(scores),
        "min": min(scores),
        "average": statistics.fmean(scores),
        "std": statistics.stdev(scores) if len(scores) > 1 else 0.0,
    }


def write_results_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with path.open("w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0].keys()))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(v) for k, v in row.items()})


def write_report(run_path: Path, *, task, config, human_label: str, human_path: Path) -> dict:
    """Builds the table from the run folder's rollouts and writes every report file."""
    from hybrid_torchrl.trainers.dqn import load_teacher
    from hybrid_torchrl.trainers.student import load_student

    run_path = Path(run_path)
    human = ExpertDataset.open(human_path)
    _, human_test = human.split(
        test_size=config.student.test_size, train_size=config.student.train_size, seed=config.seed
    )
    human_test = human_test[:]
    human_actions = human_test["action"].reshape(-1)

    env = task.make_env(1, config.seed, "cpu")
    obs_shape = env.observation_spec["observation"].shape[env.batch_dims :]
    predictors = {"dqn": load_teacher(env, config.dqn, run_path / "teacher")}
    for name, alpha in (("il", 0.0), ("hybrid", config.student.alpha)):
        student_config = type(config.student)(**{**vars(config.student), "alpha": alpha})
        predictors[name] = load_student(
            obs_shape, task.n_actions, student_config, run_path / "students" / name
        )
    env.close()

    rows = []
    for agent in (human_label, "dqn", "il", "hybrid"):
        rollouts = human if agent == "human" else ExpertDataset.open(run_path / "rollouts" / agent)
        row = score_row(agent, rollouts.episode_returns)
        actions = rollouts.td["action"].reshape(-1)
        done = rollouts.td["next", "done"].reshape(-1)
        if agent in predictors:
            with torch.no_grad():
                out = predictors[agent](human_test.clone())
            predicted = out["logits"] if "logits" in out.keys() else out["action"]
            row["human_agreement"] = top1_agreement(predicted, human_actions)
        else:
            row["human_agreement"] = None  # the human(-proxy) itself: nothing to compare with
        row["action_jsd_to_human"] = action_histogram_jsd(actions, human_actions, task.n_actions)
        row["action_change_rate"] = action_change_rate(actions, done=done)
        rows.append(row)

    write_results_csv(run_path / "results.csv", rows)
    charts = _charts(run_path, rows)
    (run_path / "report.md").write_text(
        _markdown(run_path, task, config, rows, human_label, charts)
    )
    return {"rows": len(rows)}


def _markdown(run_path: Path, task, config, rows, human_label: str, charts: list[str]) -> str:
    stages = (
        json.loads((run_path / "stages.json").read_text())
        if (run_path / "stages.json").exists()
        else {}
    )
    lines = [f"# {task.name}: reproduction of Dossa et al.", ""]
    if human_label == "human_proxy":
        lines += [
            "**The human rows are scripted human-proxy data (`human_proxy`), not human play.** "
            "Pass `--human PATH` with a dataset recorded by `hybrid-torchrl play` to use a person's play.",
            "",
        ]
    else:
        lines += [
            "The human rows come from a dataset recorded from a person at the keyboard (`human`).",
            "",
        ]
    header = [
        "Agent",
        "Episodes",
        "Max",
        "Min",
        "Average",
        "Std",
        "Human agreement (top-1)",
        "Action JSD to human",
        "Action change rate",
    ]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        lines.append(
            "| " + " | ".join(_fmt(row[c]) if row[c] is not None else "–" for c in COLUMNS) + " |"
        )
    lines += [
        "",
        f"Profile `{config.profile}`, seed {config.seed}, {config.evaluation.episodes} "
        "evaluation episodes per agent.",
        "",
    ]
    lines += [
        "## Settings",
        "",
        f"- teacher observation: `{config.dqn.obs_key}`; students: "
        f"{config.env.frame_stack} stacked {config.env.frame_size}x{config.env.frame_size} frames",
        f"- DQN: {config.dqn.total_frames} frames, lr {config.dqn.lr}, batch {config.dqn.batch_size}, "
        f"gamma {config.dqn.gamma}",
        f"- students: alpha {config.student.alpha} (hybrid) / 0 (IL), T {config.student.temperature}, "
        f"lr {config.student.lr}, dropout {config.student.dropout}, {config.student.epochs} epochs, "
        f"split {config.student.train_size} / {config.student.test_size} per source",
        f"- full config: `config.yaml`; machine: {platform.machine()}, torch {torch.__version__}",
        "",
    ]
    if stages:
        lines += ["## Timings", "", "| stage | seconds |", "|---|---|"]
        lines += [f"| {name} | {facts.get('seconds', '–')} |" for name, facts in stages.items()]
        lines.append("")
    lines += [f"![{c}]({c})" for c in charts]
    return "\n".join(lines) + "\n"


def _charts(run_path: Path, rows: list[dict[str, Any]]) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.bar(
        [r["agent"] for r in rows],
        [r["average"] for r in rows],
        yerr=[r["std"] for r in rows],
        capsize=4,
    )
    ax.set_ylabel("score (mean ± std)")
    ax.set_title("Evaluation score per agent")
    fig.tight_layout()
    fig.savefig(run_path / "scores.png")
    plt.close(fig)
    names.append("scores.png")

    fig, ax = plt.subplots(figsize=(6, 4))
    plotted = False
    for name in ("il", "hybrid"):
        curve = run_path / "students" / name / "curve.csv"
        if not curve.exists():
            continue
        with curve.open() as file:
            data = list(csv.DictReader(file))
        for source in sorted({r["source"] for r in data}):
            points = [
                (int(r["epoch"]), float(r["test_accuracy"])) for r in data if r["source"] == source
            ]
            ax.plot(*zip(*points, strict=True), marker="o", label=f"{name} on {source} test")
            plotted = True
    if plotted:
        ax.set_xlabel("epoch")
        ax.set_ylabel("test accuracy")
        ax.legend()
        ax.set_title("Student learning curves")
        fig.tight_layout()
        fig.savefig(run_path / "learning_curves.png")
        names.append("learning_curves.png")
    plt.close(fig)

    score_csv = (
        next((run_path / "logs").rglob("score/mean.csv"), None)
        if (run_path / "logs").exists()
        else None
    )
    if score_csv is not None:
        steps, values = [], []
        for line in score_csv.read_text().splitlines():
            parts = line.split(",")
            try:
                steps.append(float(parts[0]))
                values.append(float(parts[1]))
            except (ValueError, IndexError):
                continue
        if steps:
            fig, ax = plt.subplots(figsize=(6, 4))
            ax.plot(steps, values)
            ax.set_xlabel("frames")
            ax.set_ylabel("episode score")
            ax.set_title("DQN teacher training")
            fig.tight_layout()
            fig.savefig(run_path / "teacher_curve.png")
            plt.close(fig)
            names.append("teacher_curve.png")
    return names


def _fmt(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.4g}" if abs(value) < 1 else f"{value:.2f}"
    return str(value)
