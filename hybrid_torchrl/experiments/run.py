"""What one reproduction run is made of: a :class:`Task` (an env and how it is reproduced) and
the :class:`Run` context every stage receives.

A task is an env plus two strategies:

* a :class:`Method`, the paper's training scheme for its action space: a DQN teacher and
  DistillMixLoss students for discrete actions, a DDPG teacher and MixedGAILLoss students for
  continuous ones (:mod:`hybrid_torchrl.experiments.methods`);
* a :class:`Report`, the table of the env's results: the game score of Tables V-VI, or the
  driving figures of section V-C (:mod:`hybrid_torchrl.experiments.reports`).

The chain (:mod:`hybrid_torchrl.experiments.chain`) runs the same stages for every task and asks
the method and the report for what differs.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from hybrid_torchrl.algorithms.common import EnvFactory
from hybrid_torchrl.data import DatasetView, ExpertDataset
from hybrid_torchrl.evaluation.features import JudgeFeatures
from hybrid_torchrl.evaluation.run_judge import RunJudge
from hybrid_torchrl.experiments.config import RunConfig, to_dict
from hybrid_torchrl.experiments.layout import RunLayout
from hybrid_torchrl.modules import Policy
from hybrid_torchrl.trainers.logging import close_logger, make_logger

__all__ = ["Method", "Report", "Run", "Task"]


class Method(Protocol):
    """How a task trains its agents: an RL teacher, then students imitating a mixture of it and
    the human(-proxy)."""

    teacher: str
    """The teacher's agent name (``"dqn"``, ``"ddpg"``)."""

    def students(self, config: Any) -> dict[str, float]:
        """Student agent name -> its alpha, the RL expert's weight (the IL-only one first)."""
        ...

    def student_inputs(self, alpha: float) -> tuple[str, ...]:
        """The stages whose outputs a student with ``alpha`` trains on (``"human"``,
        ``"rl_expert"``): with ``parallel_stages`` it starts once they have finished."""
        ...

    def demonstrations(self, config: Any, source: str) -> dict[str, int]:
        """How much ``source`` (``"human"`` or ``"rl_expert"``) records: ``{"frames": n}`` or
        ``{"episodes": n}``."""
        ...

    def human_split(self, config: Any, human: ExpertDataset) -> tuple[DatasetView, DatasetView]:
        """``(train, test)`` of the human(-proxy) data: the students train on ``train`` (or a
        part of it) and the report compares actions on ``test``."""
        ...

    def train_teacher(self, run: Run, logger: Logger) -> dict[str, Any]:
        """Trains (or resumes) the teacher into ``run.layout.teacher_dir``; returns its facts."""
        ...

    def load_teacher(self, run: Run, env: EnvBase, device: str) -> TensorDictModule:
        """The trained teacher, in eval mode."""
        ...

    def teacher_policy(self, run: Run, teacher: TensorDictModule) -> Policy:
        """The teacher as it plays: its greedy or deterministic action."""
        ...

    rl_expert_rename: dict[str, str]
    """Keys renamed when the teacher's play is recorded (its Q-values, for distillation)."""

    def train_student(
        self, run: Run, alpha: float, out_dir: Any, *, name: str, logger: Logger
    ) -> dict[str, Any]:
        """Trains (or resumes) one student with ``alpha`` into ``out_dir``; returns its facts."""
        ...

    def load_student(
        self, run: Run, env: EnvBase, alpha: float, out_dir: Any, device: str
    ) -> TensorDictModule:
        """A trained student, in eval mode."""
        ...

    def student_policy(self, run: Run, student: TensorDictModule) -> Policy:
        """A student as it plays (``evaluation.student_actions``)."""
        ...


class Report(Protocol):
    """The results table of a task's runs."""

    title: str
    columns: tuple[str, ...]
    score: tuple[str, str]
    """The columns of the score's mean and std (the sweep's y axis)."""
    x_metrics: tuple[str, ...]
    """Human-likeness columns the sweep can put on its x axis."""
    person_note: str
    """What the report says of a person's recording's rows (``--human``), if anything."""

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
        """One agent's row, from its evaluation episodes and, for trained agents, its model."""
        ...

    def tables(self, run: Run, rows: list[dict[str, Any]], human_test: TensorDictBase) -> list[str]:
        """The Markdown tables of ``rows`` with the notes that explain their columns."""
        ...

    def settings(self, run: Run) -> list[str]:
        """Markdown bullet lines naming the settings that produced the table."""
        ...

    def charts(self, run: Run, rows: list[dict[str, Any]], human: ExpertDataset) -> list[str]:
        """Writes the report's charts into the run folder; returns their file names."""
        ...


@dataclass(frozen=True)
class Task:
    """One env of the paper and how a run reproduces it.

    Attributes:
        name: short name (``"apple"``, ``"gopher"``, ``"torcs"``), the config folder's.
        env_id: the id stored in datasets.
        method: how the agents are trained.
        report: the results table.
        make_env: ``make_env(num_envs, seed, device) -> EnvBase`` for recording and training.
        make_human_proxy: ``make_human_proxy(seed) -> policy`` writing ``"action"``.
        judge_features: what the human-likeness judge reads.
        play_command: how a person records their play for ``--human``.
        make_eval_env: the env of the evaluation episodes (a longer time limit, say);
            ``None``: ``make_env``.
        make_teacher_env: the env of the teacher's training only (``env.teacher_game``);
            ``None``: ``make_env``.
        make_student_env: the env of the students' training, where it differs from the
            recordings' (longer races, say); ``None``: ``make_env``.
        metadata: facts stored with every dataset and rollout (track, car, time step, ...).
        human_proxy_metadata: facts stored with the human proxy's recordings and rollouts.
        rollout_metadata: facts stored with evaluation rollouts (``{"fps": 10}``, for clips).
        check_human: raises ``ValueError`` when a person's recording (``--human``) was made in
            another setting than the run's; ``None`` accepts any.
        eval_exclude_keys: keys not kept in evaluation rollouts (large frames, say).
        make_footage_env: like ``make_eval_env``, but its steps also carry frames a person can
            judge (Gopher's colour screen); ``None``: no footage (the Apple game's clips render
            from the rollouts' state; TORCS has no renderer).
        footage_seconds: length of each footage episode in seconds of play.
        footage_exclude_keys: keys not kept in footage.
        rest_action: the action of a player who does nothing (the always-resting control
            agent of the human-likeness tests).
        score_note: what a reader must know before reading the scores (a game calibrated to
            the paper's table, say); the report prints it above the table.
    """

    name: str
    env_id: str
    method: Method
    report: Report
    make_env: EnvFactory
    make_human_proxy: Callable[[int], Policy]
    judge_features: JudgeFeatures
    play_command: str
    make_eval_env: EnvFactory | None = None
    make_teacher_env: EnvFactory | None = None
    make_student_env: EnvFactory | None = None
    metadata: dict[str, Any] = field(default_factory=dict)
    human_proxy_metadata: dict[str, Any] = field(default_factory=dict)
    rollout_metadata: dict[str, Any] = field(default_factory=dict)
    check_human: Callable[[ExpertDataset], None] | None = None
    eval_exclude_keys: tuple = ("collector",)
    make_footage_env: EnvFactory | None = None
    footage_seconds: float = 60.0
    footage_exclude_keys: tuple = ("collector", "observation", ("next", "observation"))
    rest_action: Any = None
    score_note: str = ""

    @property
    def eval_env(self) -> EnvFactory:
        return self.make_eval_env or self.make_env

    @property
    def teacher_env(self) -> EnvFactory:
        return self.make_teacher_env or self.make_env

    @property
    def student_env(self) -> EnvFactory:
        return self.make_student_env or self.make_env

    def layout(self, config: Any, path: Any, *, human_label: str) -> RunLayout:
        """The run folder of this task at ``path``."""
        return RunLayout(
            path,
            teacher=self.method.teacher,
            students=tuple(self.method.students(config)),
            human_label=human_label,
        )


@dataclass
class Run:
    """What every stage of a run receives.

    Attributes:
        task: the env and how it is reproduced.
        config: the validated run config.
        layout: the run folder.
        device: the resolved device (``"cpu"``, ``"cuda"``).
        human_dataset: a person's recording (``--human``), or ``None`` for the proxy.
        progress: show progress bars.
    """

    task: Task
    config: Any
    layout: RunLayout
    device: str
    human_dataset: Any = None
    progress: bool = True

    @property
    def seed(self) -> int:
        return self.config.seed

    @contextlib.contextmanager
    def logger(self, agent: str) -> Iterator[Logger]:
        """A logger of one trained agent at ``logs/<agent>/``, closed however the block ends.

        One per agent: the teacher and every student log ``train/*`` under the same names.
        """
        config: RunConfig = self.config
        logger = make_logger(
            config.logger.backend,
            exp_name=agent,
            log_dir=self.layout.logs_dir,
            config=to_dict(config),
        )
        try:
            yield logger
        finally:
            close_logger(logger)

    def training_options(self, logger: Logger, *, collector: bool = True) -> dict[str, Any]:
        """The keyword arguments every trainer of a run takes: its seed, device, logger,
        progress bar and (for the collector-based ones) the collector backend."""
        options = {
            "seed": self.seed,
            "device": self.device,
            "logger": logger,
            "progress": self.progress,
        }
        if collector:
            options["collector"] = self.config.collector
        return options

    def probe_env(self, device: str | None = None) -> EnvBase:
        """One env of the task, for the specs that networks are built from."""
        return self.task.make_env(1, self.seed, device or self.device)
