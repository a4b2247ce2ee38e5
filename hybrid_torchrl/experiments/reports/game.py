"""The results table of a discrete-action game run (Apple game, Gopher).

Columns follow the paper's Tables V and VI (Max, Min, Average, Std of the score over the
evaluation episodes) plus human-likeness (:func:`~hybrid_torchrl.evaluation.games.game_row`):
each agent's top-1 agreement with the held-out human(-proxy) test actions, two behaviour
statistics against the human(-proxy) data, and the secondary judge's ``judge_human_pct``; the
report adds each agent's two-sample test (:mod:`hybrid_torchrl.evaluation.human_likeness`).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from typing import Any

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.evaluation.games import COLUMNS, game_row
from hybrid_torchrl.evaluation.run_judge import RunJudge
from hybrid_torchrl.evaluation.significance import welch_t_test
from hybrid_torchrl.experiments.reports.common import (
    agent_episodes,
    bar_chart,
    curve_chart,
    markdown_table,
    read_scalar_csv,
)
from hybrid_torchrl.experiments.run import Run
from hybrid_torchrl.objectives.functional import temperature_softmax

__all__ = ["COLUMNS", "GameReport", "ordering_tests", "softened_teacher_note"]

HEADER = (
    "Agent",
    "Episodes",
    "Max",
    "Min",
    "Average",
    "Std",
    "Human agreement (top-1)",
    "Action JSD to human",
    "Action change rate",
)


@dataclass(frozen=True)
class GameReport:
    """The score table of Tables V-VI with human-likeness columns.

    Args:
        n_actions: size of the game's discrete action space.
    """

    n_actions: int
    title: str = "reproduction of Dossa et al."
    columns: tuple[str, ...] = COLUMNS
    score: tuple[str, str] = ("average", "std")
    x_metrics: tuple[str, ...] = ("identified_as_human_pct", "human_agreement")
    person_note: str = ""

    def row(
        self,
        run: Run,
        agent: str,
        episodes: ExpertDataset,
        *,
        model: TensorDictModule | None,
        human: ExpertDataset,
        human_test: TensorDictBase,
        judge: RunJudge | None,
    ) -> dict[str, Any]:
        return game_row(
            agent,
            episodes,
            n_actions=self.n_actions,
            human_test=human_test,
            predictor=model,
            judge=judge,
        )

    def tables(self, run: Run, rows: list[dict[str, Any]], human_test: TensorDictBase) -> list[str]:
        return [
            *markdown_table(rows, self.columns[: len(HEADER)], HEADER),
            "",
            f"Human agreement: top-1 agreement with {len(human_test)} held-out "
            f"`{run.layout.human_label}` test actions on the human's states.",
            "",
            *ordering_tests(run),
        ]

    def settings(self, run: Run) -> list[str]:
        config = run.config
        dqn, student, env = config.dqn, config.student, config.env
        teacher_only = ", ".join(f"`{key}={value}`" for key, value in env.teacher_game.items())
        return [
            f"- teacher observation: `{dqn.obs_key}`; students: {env.frame_stack} stacked "
            f"{env.frame_size}x{env.frame_size} frames"
            + (
                ", an episode's first stacks padded with blank frames"
                if env.frame_padding == "zeros"
                else ""
            ),
            f"- DQN: {dqn.total_frames} frames, lr {dqn.lr}, batch {dqn.batch_size}, "
            f"gamma {dqn.gamma}, {dqn.loss_function} loss"
            + (", Double DQN" if dqn.double_dqn else "")
            + (", dueling network" if dqn.dueling else "")
            + (f", {dqn.n_steps}-step targets" if dqn.n_steps > 1 else "")
            + f", one update per {dqn.update_every} frames"
            + (f", rewards clipped to ±{dqn.reward_clip:g}" if dqn.reward_clip else "")
            + (f", rewards scaled by {dqn.reward_scale:g}" if dqn.reward_scale != 1 else "")
            + (f"; its training env only: {teacher_only}" if teacher_only else ""),
            softened_teacher_note(run),
            f"- students: alpha {student.alpha} (hybrid) / 0 (IL), T {student.temperature}, "
            f"lr {student.lr}, dropout {student.dropout}, {student.epochs} epochs, "
            f"split {student.train_size} / {student.test_size} per source, "
            f"`{student.cnn}` frame torso"
            + (
                ", factored head (rest or move from the frame stack, the move's direction from "
                "the last frame)"
                if student.head == "factored"
                else ""
            ),
        ]

    def charts(self, run: Run, rows: list[dict[str, Any]], human: ExpertDataset) -> list[str]:
        layout = run.layout
        names = [
            bar_chart(
                layout.chart("scores.png"),
                rows,
                mean="average",
                std="std",
                ylabel="score (mean ± std)",
                title="Evaluation score per agent",
            )
        ]
        curves = []
        for name in layout.students:
            curve = layout.student_dir(name) / "curve.csv"
            if not curve.exists():
                continue
            with curve.open() as file:
                data = list(csv.DictReader(file))
            for source in sorted({r["source"] for r in data}):
                points = [
                    (int(r["epoch"]), float(r["test_accuracy"]))
                    for r in data
                    if r["source"] == source
                ]
                epochs, accuracies = (list(v) for v in zip(*points, strict=True))
                curves.append((f"{name} on {source} test", epochs, accuracies))
        names.append(
            curve_chart(
                layout.chart("learning_curves.png"),
                curves,
                xlabel="epoch",
                ylabel="test accuracy",
                title="Student learning curves",
            )
        )
        steps, values = read_scalar_csv(layout.scalar_log(layout.teacher, "train/score/mean"))
        greedy_steps, greedy_values = read_scalar_csv(
            layout.scalar_log(layout.teacher, "train/greedy_score")
        )
        names.append(
            curve_chart(
                layout.chart("teacher_curve.png"),
                [
                    # Episodes of the training env: with env.teacher_game's lost life terminal,
                    # lives.
                    ("training episodes (exploring)", steps, values),
                    ("greedy, validation games", greedy_steps, greedy_values),
                ],
                xlabel="frames",
                ylabel="score",
                title="DQN teacher training",
            )
        )
        return [name for name in names if name is not None]


def ordering_tests(run: Run) -> list[str]:
    """The paper's score orderings (RL > hybrid > human >= IL), each with Welch's t-test over
    the evaluation episodes (one-sided p of the claim)."""
    layout = run.layout
    human, teacher = layout.human_label, layout.teacher
    human_data = ExpertDataset.open(layout.human_data, verify=False)  # verified by the report
    claims = [(teacher, "hybrid"), ("hybrid", human), (human, "il"), ("hybrid", "il")]
    lines = [
        "Score orderings (Table V/VI's: RL > hybrid > human >= IL), Welch's t-test over the "
        "evaluation episodes; p: one-sided p-value of the claim.",
        "",
        "| claim | difference of means | t | df | p |",
        "|---|---|---|---|---|",
    ]
    for better, worse in claims:
        if better not in layout.agents or worse not in layout.agents:
            continue
        a, b = (
            agent_episodes(run, agent, human_data, verify=False).episode_returns
            for agent in (better, worse)
        )
        if len(a) < 2 or len(b) < 2:
            continue
        test = welch_t_test(a, b)
        lines.append(
            f"| {better} > {worse} | {test.difference:.4g} | {test.t:.3g} | {test.df:.3g} | "
            f"{test.p_greater:.3g} |"
        )
    return lines


def softened_teacher_note(run: Run) -> str:
    """How much the distillation target says: the mean entropy of the softened teacher policy
    softmax(Q / T) on the RL-expert states, against ln(number of actions) for a uniform one."""
    data = ExpertDataset.open(run.layout.rl_expert_data, verify=False)
    values = data.storage_td["teacher_action_value"].float()
    temperature = run.config.student.temperature
    policy = temperature_softmax(values, temperature)
    entropy = -(policy * policy.clamp_min(1e-12).log()).sum(-1).mean().item()
    uniform = math.log(values.shape[-1])
    spread = (values.max(-1).values - values.min(-1).values).mean().item()
    dqn = run.config.dqn
    if dqn.reward_clip:
        learnt_on = f"rewards clipped to ±{dqn.reward_clip:g}"
    elif dqn.reward_scale != 1:
        learnt_on = f"the game's rewards times {dqn.reward_scale:g}"
    else:
        learnt_on = "the game's rewards"
    return (
        f"- softened teacher (T {temperature}) on the RL-expert states: mean entropy "
        f"{entropy:.3f} nats against ln {values.shape[-1]} = {uniform:.3f} for a uniform policy; "
        f"the teacher's Q-values, learnt on {learnt_on}, spread {spread:.3g} across actions on "
        "average (T assumes Q-values on the game's score scale)"
    )
