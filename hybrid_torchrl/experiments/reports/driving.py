"""The driving table of a TORCS run (section V-C): one row per agent, the human(-proxy), DDPG,
GAIL and the hybrid, over its evaluation episodes (:mod:`hybrid_torchrl.evaluation.driving`).

A dataset recorded by a person (``hybrid-torchrl play torcs --record``) has no info entries and no
fresh rollouts: its row is computed from the recording itself (distance from the rewards, speed
from the observation, off-track events from ``trackPos``; laps and collisions stay empty).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.torcs.env import OBSTACLE_CONTACT_DISTANCE
from hybrid_torchrl.evaluation.driving import COLUMNS, driving_row, step_speeds
from hybrid_torchrl.evaluation.run_judge import RunJudge
from hybrid_torchrl.experiments.reports.common import (
    bar_chart,
    curve_chart,
    markdown_table,
    pyplot,
    read_scalar_csv,
)
from hybrid_torchrl.experiments.run import Run

__all__ = ["COLUMNS", "DrivingReport"]

DRIVING_HEADER = (
    "Agent",
    "Episodes",
    "Distance (m)",
    "Distance std",
    "Laps",
    "Mean speed (km/h)",
    "Collisions",
    "Obstacle collisions",
    "Off-track events",
)
LIKENESS_HEADER = (
    "Agent",
    "Action MSE",
    "Action log-lik.",
    "Speed W1 (km/h)",
    "Steer W1",
)


@dataclass(frozen=True)
class DrivingReport:
    """Distance, laps, speed, collisions and off-track events, then human-likeness."""

    title: str = "reproduction of Dossa et al. (section IV-C)"
    columns: tuple[str, ...] = COLUMNS
    score: tuple[str, str] = ("distance_mean", "distance_std")
    x_metrics: tuple[str, ...] = ("identified_as_human_pct",)
    person_note: str = (
        "its driving figures are computed from that recording (no laps or collisions there)"
    )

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
        # The teacher is a deterministic actor; the students are Gaussian policies, whose
        # likelihood of the human's actions is measured too.
        is_teacher = agent == run.layout.teacher
        return driving_row(
            agent,
            episodes,
            human=human,
            human_test=human_test,
            actor=model if is_teacher else None,
            gaussian=None if is_teacher else model,
            judge=judge,
        )

    def tables(self, run: Run, rows: list[dict[str, Any]], human_test: TensorDictBase) -> list[str]:
        config, human_label = run.config, run.layout.human_label
        env, evaluation = config.env, config.evaluation
        sampling = evaluation.student_actions == "sample"
        distribution = config.gail.policy_distribution
        return [
            "## Driving",
            "",
            *markdown_table(rows, COLUMNS[:9], DRIVING_HEADER),
            "",
            f"{evaluation.episodes} evaluation episodes per agent of at most "
            f"{evaluation.max_episode_seconds:g} s simulated on `{env.track}` with "
            f"{env.obstacles} parked car(s); GAIL and the hybrid "
            + ("sample their actions" if sampling else _STUDENT_GAUSSIAN[distribution][0])
            + ", DDPG drives its deterministic actor (TORCS has no randomness of its own, so its "
            "episodes can repeat exactly); the parked cars stand elsewhere in each episode, drawn "
            "from the evaluation seed, the same places for every agent and none of them a "
            "recorded episode's. Collisions: simulator ticks at which the car's damage rose "
            "(pushing against a parked car counts every tick); obstacle collisions: those of them "
            f"with a parked car within {OBSTACLE_CONTACT_DISTANCE:g} m (centre to centre, as the "
            "opponent sensors measure); off-track events: times the car left the track.",
            "",
            "## Human-likeness",
            "",
            *markdown_table(rows, ("agent", *COLUMNS[9:13]), LIKENESS_HEADER),
            "",
            f"- action MSE and log-likelihood on {len(human_test)} held-out `{human_label}` "
            f"transitions ({config.data.human_test_fraction:g} of the recording, never trained "
            "on); GAIL and the hybrid: MSE of their deterministic action, log-likelihood (nats "
            "per step, higher is closer) under Normal(loc, scale) of the human's actions "
            + _STUDENT_GAUSSIAN[distribution][1]
            + "; DDPG is deterministic, so it has no log-likelihood",
            f"- speed and steering W1: Wasserstein distances between each agent's per-step speed "
            f"and steering in its evaluation episodes and those of `data/{human_label}` (the "
            f"`{human_label}` row measures its own rollouts against its recording)",
            (
                "- TORCS and the DDPG actor are deterministic: the teacher's recorded episodes "
                "differ by where the parked cars stand, which each episode draws from its seed"
                if env.obstacles
                else "- TORCS and the DDPG actor are deterministic: the teacher's recorded "
                "episodes repeat one trajectory, so the judge's machine side shows it one way of "
                "driving"
            ),
        ]

    def settings(self, run: Run) -> list[str]:
        config, human_label = run.config, run.layout.human_label
        env, ddpg, gail = config.env, config.ddpg, config.gail
        if gail.policy_update == "trpo":
            policy_step = f"max KL {gail.max_kl}, value lr {gail.vf_lr}"
        else:
            policy_step = f"policy lr {gail.policy_lr}"
        return [
            f"- env: `{env.track}`, car `{env.car}`, {env.obstacles} parked car(s) "
            f"{env.obstacle_spacing:g} m apart on average (gaps within ±"
            f"{env.obstacle_jitter:g} of it, sides and gaps drawn per episode from the seed), "
            f"{env.max_episode_seconds:g} s recorded episodes, "
            f"{env.training_seconds:g} s training races, "
            f"{env.action_repeat} tick(s) per step",
            f"- demonstrations: {config.data.human_episodes} `{human_label}` episodes (if "
            f"recorded here), {config.data.rl_expert_episodes} `rl_expert` episodes of the DDPG "
            "teacher",
            f"- DDPG (torchrl DDPGLoss): {ddpg.run_frames} frames, actor lr {ddpg.actor_lr}, "
            f"critic lr {ddpg.critic_lr}, {ddpg.epoch_cycles} cycles/epoch of "
            f"{ddpg.rollout_steps} rollout steps and {ddpg.train_steps} train steps, batch "
            f"{ddpg.batch_size}, replay {ddpg.buffer_size}, gamma {ddpg.gamma}, tau {ddpg.tau}, "
            f"{ddpg.noise} noise sigma {ddpg.noise_sigma}",
            f"- GAIL and hybrid (MixedGAILLoss discriminator, {gail.policy_update.upper()} "
            f"policy step on the discriminator reward): alpha 0 and {config.hybrid_alpha}, "
            f"{gail.total_frames} frames each, batch {gail.frames_per_batch}, g_step "
            f"{gail.g_step}, d_step {gail.d_step} ({gail.discriminator_steps} discriminator steps), "
            f"{policy_step}, discriminator lr {gail.d_lr}, "
            f"gamma {gail.gamma}",
        ]

    def charts(self, run: Run, rows: list[dict[str, Any]], human: ExpertDataset) -> list[str]:
        layout = run.layout
        names = [
            bar_chart(
                layout.chart("distance.png"),
                rows,
                mean="distance_mean",
                std="distance_std",
                ylabel="distance raced per episode (m, mean ± std)",
                title="Evaluation distance per agent",
            )
        ]
        plt = pyplot()
        fig, ax = plt.subplots(figsize=(6, 4))
        for row in rows:
            folder = layout.rollouts(row["agent"])
            dataset = ExpertDataset.open(folder, verify=False) if folder.exists() else human
            ax.hist(
                step_speeds(dataset.td).numpy(),
                bins=40,
                histtype="step",
                density=True,
                label=row["agent"],
            )
        ax.hist(
            step_speeds(human.td).numpy(),
            bins=40,
            histtype="stepfilled",
            alpha=0.25,
            density=True,
            label=f"data/{layout.human_label}",
        )
        ax.set_xlabel("speed (km/h)")
        ax.set_ylabel("share of steps")
        ax.legend()
        ax.set_title("Speed distribution")
        fig.tight_layout()
        fig.savefig(layout.chart("speed.png"))
        plt.close(fig)
        names.append("speed.png")

        curves = [
            (agent, *read_scalar_csv(layout.scalar_log(agent, "train/score/mean")))
            for agent in layout.trained_agents
        ]
        # The teacher's greedy validation races (ddpg.eval_every): the best one is the teacher.
        curves.append(
            (
                f"{layout.teacher}, greedy validation",
                *read_scalar_csv(layout.scalar_log(layout.teacher, "train/greedy_score")),
            )
        )
        names.append(
            curve_chart(
                layout.chart("training_curves.png"),
                curves,
                xlabel="frames",
                ylabel="episode distance raced (m)",
                title="Training: env return of finished episodes",
            )
        )
        return [name for name in names if name is not None]


_STUDENT_GAUSSIAN = {
    "normal": (
        "take their Gaussian's mean, clipped to the action's bounds",
        "as they are (their plain Gaussian's space)",
    ),
    "tanh_normal": (
        "take tanh(loc)",
        "' atanh, clamped to ±0.999 (their tanh-Gaussian's pre-tanh space)",
    ),
}
"""By ``gail.policy_distribution``: the students' deterministic action, and the space their
log-likelihood of the human's actions is taken in, in the report's words."""
