"""The results of a run: ``results.csv``, ``report.md``, ``judge.json`` and charts.

:func:`write_report` is the same for every env; the task's
:class:`~hybrid_torchrl.experiments.run.Report` gives the columns of its table, how one agent's
row is measured, the settings worth naming and the charts: :class:`GameReport` for the Apple game
and Gopher (the score of the paper's Tables V-VI), :class:`DrivingReport` for TORCS (section V-C).
"""

from __future__ import annotations

import platform
from typing import Any

import torch
from tensordict import TensorDictBase

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.data.meta import write_json_atomic
from hybrid_torchrl.evaluation.human_likeness import (
    LIKENESS_COLUMNS,
    HumanLikeness,
    likeness_columns,
)
from hybrid_torchrl.evaluation.run_judge import RunJudge, judge_unavailable_reason
from hybrid_torchrl.experiments.agents import CONTROLS, load_agents
from hybrid_torchrl.experiments.config import config_deviations
from hybrid_torchrl.experiments.deviations import deviations_markdown
from hybrid_torchrl.experiments.reports.common import (
    agent_episodes,
    format_interval,
    format_value,
    source_banner,
    timings_section,
    write_results_csv,
)
from hybrid_torchrl.experiments.reports.driving import DrivingReport
from hybrid_torchrl.experiments.reports.game import GameReport
from hybrid_torchrl.experiments.run import Run

__all__ = [
    "DrivingReport",
    "GameReport",
    "agent_episodes",
    "determinism_note",
    "fit_judge",
    "human_likeness",
    "human_test_split",
    "measure_agents",
    "write_report",
]


def fit_judge(run: Run) -> tuple[RunJudge | None, str | None]:
    """The run's human-likeness judge, or ``(None, reason)`` when its data is too short.

    Every other problem (missing keys, bad actions) raises: only a too-short recording leaves
    the column empty, and the report then says why.
    """
    layout, config = run.layout, run.config
    reason = judge_unavailable_reason(
        layout.human_data, layout.rl_expert_data, window=config.judge.window
    )
    if reason is not None:
        return None, reason
    judge = RunJudge.fit(
        layout.human_data,
        layout.rl_expert_data,
        features=run.task.judge_features,
        human_label=layout.human_label,
        machine_label=layout.teacher,
        seed=config.seed,
        window=config.judge.window,
        epochs=config.judge.epochs,
    )
    return judge, None


def human_likeness(run: Run, human: ExpertDataset) -> HumanLikeness:
    """The run's two-sample tests: the human(-proxy) reference and held-out split."""
    config = run.config
    c2st = config.c2st
    return HumanLikeness.prepare(
        human,
        run.task.judge_features,
        human_label=run.layout.human_label,
        window=config.judge.window,
        holdout=c2st.holdout,
        folds=c2st.folds,
        permutations=c2st.permutations,
        bootstrap=c2st.bootstrap,
        max_windows_per_episode=c2st.max_windows_per_episode,
        seed=config.seed,
    )


def human_test_split(run: Run, human: ExpertDataset) -> TensorDictBase:
    """The held-out human(-proxy) transitions, the part the students never trained on."""
    _, test = run.task.method.human_split(run.config, human)
    return test[:]


def measure_agents(
    run: Run,
    judge: RunJudge | None,
    likeness: HumanLikeness,
    human: ExpertDataset,
    human_test: TensorDictBase,
) -> list[dict[str, Any]]:
    """Every agent's row of the table, in :attr:`RunLayout.agents` order: the report's own
    columns, then the two-sample test's (the human row's from its held-out episodes)."""
    models = load_agents(run, device="cpu")
    rows = []
    for agent in run.layout.agents:
        episodes = agent_episodes(run, agent, human)
        row = run.task.report.row(
            run,
            agent,
            episodes,
            model=models.get(agent),
            human=human,
            human_test=human_test,
            judge=judge,
        )
        test = likeness.human_row() if agent == run.layout.human_label else likeness.agent(episodes)
        rows.append({**row, **likeness_columns(test)})
    return rows


def measure_controls(
    run: Run, judge: RunJudge | None, likeness: HumanLikeness
) -> list[dict[str, Any]]:
    """The control agents' rows: episodes, the two-sample test's columns, the judge's figure."""
    rows = []
    for name in CONTROLS:
        episodes = ExpertDataset.open(run.layout.controls(name))
        rows.append(
            {
                "agent": name,
                "episodes": episodes.num_episodes,
                **likeness_columns(likeness.agent(episodes)),
                "judge_human_pct": (
                    judge.identified_as_human_pct(episodes) if judge is not None else None
                ),
            }
        )
    return rows


def likeness_table(rows: list[dict[str, Any]]) -> list[str]:
    """Markdown table of the two-sample test's columns (and the judge's) of ``rows``."""
    lines = [
        "| Agent | Episodes tested | C2ST accuracy [95 % CI] | p-value | Identified as human (%) "
        "[95 % CI] | Judge: human (%) |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        accuracy = format_interval(row["c2st_accuracy"], row["c2st_low"], row["c2st_high"])
        identified = format_interval(
            row["identified_as_human_pct"],
            row["identified_as_human_low"],
            row["identified_as_human_high"],
        )
        lines.append(
            f"| {row['agent']} | {format_value(row['c2st_episodes'])} | {accuracy} | "
            f"{format_value(row['c2st_p_value'])} | {identified} | "
            f"{format_value(row['judge_human_pct'])} |"
        )
    return lines


def determinism_note(run: Run) -> str:
    """Whether the same command with the same seed gives this table again, and if not, why."""
    collector = run.config.collector
    notes = [
        "every env, sampler, network initialisation and policy draw is seeded, and "
        "`torch.use_deterministic_algorithms` is on"
    ]
    if collector.backend == "single":
        notes.append(
            "with the single-process collector the chain repeats to the digit on the same "
            "machine (the test suite checks it on the Gopher smoke chain)"
        )
    elif collector.backend == "multiprocess" and collector.sync:
        notes.append(
            "the trainers collect in worker processes (`collector.backend=multiprocess`): the "
            "workers are seeded, but when each sees new weights depends on the OS's scheduling, "
            "so repeats are not checked to match"
        )
    else:
        notes.append(
            f"the trainers collect with `collector.backend={collector.backend}` "
            f"(sync={collector.sync}): batches arrive in the order the workers finish, so the "
            "training stages do not repeat exactly"
        )
    if run.device != "cpu":
        notes.append(f"on {run.device}, ops without a deterministic kernel warn as they run")
    return "; ".join(notes)


def write_report(run: Run) -> dict[str, Any]:
    """Builds the table from the run folder's rollouts and writes every report file."""
    task, config, layout = run.task, run.config, run.layout
    report = task.report
    human = ExpertDataset.open(layout.human_data)
    human_test = human_test_split(run, human)
    judge, no_judge = fit_judge(run)
    likeness = human_likeness(run, human)
    rows = measure_agents(run, judge, likeness, human, human_test)
    controls = measure_controls(run, judge, likeness)

    write_results_csv(layout.results_file, rows, (*report.columns, *LIKENESS_COLUMNS))
    write_json_atomic(
        layout.judge_file, judge.to_dict() if judge is not None else {"unavailable": no_judge}
    )
    write_json_atomic(
        layout.likeness_file,
        {
            **likeness.to_dict(),
            "agents": {row["agent"]: row for row in rows},
            "controls": {row["agent"]: row for row in controls},
        },
    )
    charts = report.charts(run, rows, human)

    lines = [f"# {task.name}: {report.title}", ""]
    lines += source_banner(layout.human_label, task.play_command, report.person_note)
    if config.compute_note:
        lines += [f"**Compute:** {config.compute_note}", ""]
    if task.score_note:
        lines += [f"**Calibration:** {task.score_note}.", ""]
    lines += report.tables(run, rows, human_test)
    lines += ["", "## Human-likeness: a two-sample test per agent", ""]
    lines += likeness_table(rows)
    lines += ["", *likeness.describe(), ""]
    lines += [
        "## Controls",
        "",
        "Agents the test should tell from human play: uniformly random actions (`random`) and "
        "the rest action at every step (`rest`), on the same evaluation games.",
        "",
        *likeness_table(controls),
        "",
        "## Secondary judge (human(-proxy) vs RL teacher)",
        "",
    ]
    if judge is not None:
        lines += judge.describe()
    else:
        lines.append(f"No judge was trained, so `judge_human_pct` is empty: {no_judge}.")
    lines += [
        "",
        "## Settings",
        "",
        f"- profile `{config.profile}`, seed {config.seed}, {config.evaluation.episodes} "
        f"evaluation episodes per agent ({config.evaluation.student_actions} student actions); "
        "full config in `config.yaml`",
        *report.settings(run),
        f"- determinism: {determinism_note(run)}",
        f"- machine: {platform.machine()}, torch {torch.__version__}",
        "",
        "## Departures from the paper",
        "",
        *deviations_markdown(config_deviations(task.name, config), profile=config.profile),
        "",
    ]
    lines += timings_section(layout.ledger_file)
    lines += [f"![{chart}]({chart})" for chart in charts]
    layout.report_file.write_text("\n".join(lines) + "\n")
    return {"rows": len(rows)}
