"""The paper's two training schemes, as the chain's :class:`~hybrid_torchrl.experiments.run.Method`.

* :class:`DiscreteMethod` (section IV-A, IV-B): a DQN teacher (Table I); students trained with
  :class:`~hybrid_torchrl.objectives.DistillMixLoss` on the teacher's recorded play and the
  human's, IL only (alpha = 0) and the hybrid (``student.alpha``).
* :class:`ContinuousMethod` (section IV-C, Fig. 4): a DDPG teacher (Table III); students trained
  by GAIL against :class:`~hybrid_torchrl.objectives.MixedGAILLoss`, GAIL on human data
  (alpha = 0) and the hybrid (``hybrid_alpha``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger

from hybrid_torchrl.algorithms.ddpg import load_ddpg, train_ddpg
from hybrid_torchrl.algorithms.dqn import load_dqn, train_dqn
from hybrid_torchrl.algorithms.gail import load_gail, train_gail
from hybrid_torchrl.algorithms.student import load_student, train_student
from hybrid_torchrl.data import DatasetView, ExpertDataset
from hybrid_torchrl.experiments.run import Run
from hybrid_torchrl.modules import (
    Policy,
    deterministic_policy,
    sampling_policy,
    student_policy,
)

__all__ = ["ContinuousMethod", "DiscreteMethod"]

# Seeds of the agents' own randomness at evaluation, apart from the envs' seeds.
_PROXY_SEED_OFFSET = 3
_STUDENT_SEED_OFFSET = 4


@dataclass(frozen=True)
class DiscreteMethod:
    """DQN teacher, DistillMixLoss students (``il`` with alpha 0, ``hybrid``).

    Args:
        n_actions: size of the game's discrete action space.
        rest_action: the game's rest (no-op) action, which ``student.head="factored"`` gives
            to its timing head.
    """

    n_actions: int
    rest_action: int | None = None
    teacher: str = "dqn"
    rl_expert_rename: dict[str, str] = field(
        # The teacher's Q-values are what DistillMixLoss softens into its targets.
        default_factory=lambda: {"action_value": "teacher_action_value"}
    )

    def students(self, config: Any) -> dict[str, float]:
        return {"il": 0.0, "hybrid": config.student.alpha}

    def student_inputs(self, alpha: float) -> tuple[str, ...]:
        return ("human", "rl_expert")  # DistillMixLoss's batches hold both, whatever alpha

    def demonstrations(self, config: Any, source: str) -> dict[str, int]:
        frames = config.data.human_frames if source == "human" else config.data.rl_expert_frames
        return {"frames": frames}

    def human_split(self, config: Any, human: ExpertDataset) -> tuple[DatasetView, DatasetView]:
        # The split train_student makes of each source (the paper's 14,500 / 1,500).
        return human.split(
            test_size=config.student.test_size,
            train_size=config.student.train_size,
            seed=config.seed,
        )

    def train_teacher(self, run: Run, logger: Logger) -> dict[str, Any]:
        config = run.config
        train_dqn(
            run.task.teacher_env,
            config.dqn,
            run.layout.teacher_dir,
            make_eval_env=run.task.eval_env,
            **run.training_options(logger),
        )
        return {"frames": config.dqn.total_frames}

    def load_teacher(self, run: Run, env: EnvBase, device: str) -> TensorDictModule:
        return load_dqn(env, run.layout.teacher_dir, run.config.dqn, device)

    def teacher_policy(self, run: Run, teacher: TensorDictModule) -> Policy:
        return deterministic_policy(teacher)

    def train_student(
        self, run: Run, alpha: float, out_dir: Path, *, name: str, logger: Logger
    ) -> dict[str, Any]:
        train_student(
            ExpertDataset.open(run.layout.rl_expert_data),
            ExpertDataset.open(run.layout.human_data),
            replace(run.config.student, alpha=alpha),
            out_dir,
            n_actions=self.n_actions,
            rest_action=self.rest_action,
            name=name,
            **run.training_options(logger, collector=False),
        )
        return {"alpha": alpha, "epochs": run.config.student.epochs}

    def load_student(
        self, run: Run, env: EnvBase, alpha: float, out_dir: Path, device: str
    ) -> TensorDictModule:
        return load_student(
            env,
            out_dir,
            replace(run.config.student, alpha=alpha),
            device,
            rest_action=self.rest_action,
        )

    def student_policy(self, run: Run, student: TensorDictModule) -> Policy:
        return student_policy(
            student, run.config.evaluation.student_actions, seed=run.seed + _STUDENT_SEED_OFFSET
        )


@dataclass(frozen=True)
class ContinuousMethod:
    """DDPG teacher, GAIL students against an alpha-mixture (``gail`` with alpha 0, ``hybrid``)."""

    teacher: str = "ddpg"
    rl_expert_rename: dict[str, str] = field(default_factory=dict)

    def students(self, config: Any) -> dict[str, float]:
        return {"gail": 0.0, "hybrid": config.hybrid_alpha}

    def student_inputs(self, alpha: float) -> tuple[str, ...]:
        # GAIL on the human data alone needs neither the teacher nor its play.
        return ("human", "rl_expert") if alpha > 0 else ("human",)

    def demonstrations(self, config: Any, source: str) -> dict[str, int]:
        episodes = (
            config.data.human_episodes if source == "human" else config.data.rl_expert_episodes
        )
        return {"episodes": episodes}

    def human_split(self, config: Any, human: ExpertDataset) -> tuple[DatasetView, DatasetView]:
        return human.split(test_size=config.data.human_test_fraction, seed=config.seed)

    def train_teacher(self, run: Run, logger: Logger) -> dict[str, Any]:
        config = run.config
        train_ddpg(
            run.task.teacher_env,
            config.ddpg,
            run.layout.teacher_dir,
            make_eval_env=run.task.eval_env,
            **run.training_options(logger),
        )
        return {"frames": config.ddpg.run_frames}

    def load_teacher(self, run: Run, env: EnvBase, device: str) -> TensorDictModule:
        return load_ddpg(env, run.layout.teacher_dir, run.config.ddpg, device)

    def teacher_policy(self, run: Run, teacher: TensorDictModule) -> Policy:
        return deterministic_policy(teacher)

    def train_student(
        self, run: Run, alpha: float, out_dir: Path, *, name: str, logger: Logger
    ) -> dict[str, Any]:
        config = run.config
        # GAIL and the hybrid see the human training split only; the report compares their
        # actions with the held-out part.
        human_train, _ = self.human_split(config, ExpertDataset.open(run.layout.human_data))
        train_gail(
            run.task.student_env,
            config.gail,
            out_dir,
            rl_expert=ExpertDataset.open(run.layout.rl_expert_data) if alpha > 0 else None,
            human=human_train,
            alpha=alpha,
            **run.training_options(logger),
        )
        return {"alpha": alpha, "frames": config.gail.total_frames}

    def load_student(
        self, run: Run, env: EnvBase, alpha: float, out_dir: Path, device: str
    ) -> TensorDictModule:
        return load_gail(env, out_dir, run.config.gail, device)

    def student_policy(self, run: Run, student: TensorDictModule) -> Policy:
        if run.config.evaluation.student_actions == "sample":
            return sampling_policy(student)
        return deterministic_policy(student)


def proxy_seed(run: Run) -> int:
    """The seed of the human proxy's own randomness when it plays the evaluation games."""
    return run.seed + _PROXY_SEED_OFFSET
