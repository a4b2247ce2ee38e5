"""Student trainer for the discrete hybrid (and its IL-only special case, alpha = 0).

Reads top to bottom: data splits, network, loss, optimiser, epochs with a test pass each. It
trains in epochs over fixed datasets, not on collected batches, so it has a loop of its own
rather than :class:`~hybrid_torchrl.algorithms.loop.TrainingLoop`; its checkpoint, config and
weights files follow the same conventions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger
from tqdm.auto import tqdm

from hybrid_torchrl.algorithms.common import load_trained, trained_run, write_config
from hybrid_torchrl.algorithms.loop import CHECKPOINT_FILE
from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.modules import CNN_LAYOUTS, STUDENT_HEADS, FactoredPolicyNet, make_student
from hybrid_torchrl.objectives import DistillMixLoss
from hybrid_torchrl.objectives import functional as fn
from hybrid_torchrl.trainers.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["StudentConfig", "evaluate_student", "load_student", "train_student"]

STUDENT_FILE = "student.pt"


@dataclass
class StudentConfig:
    """The student's hyperparameters (paper IV-A: Adam, lr 1e-4, dropout 0.5, T = 0.1)."""

    alpha: float = 0.93
    temperature: float = 0.1
    lr: float = 1e-4
    dropout: float = 0.5
    batch_size: int = 32
    epochs: int = 20
    train_size: int = 14_500
    test_size: int = 1_500
    hidden: list[int] = field(default_factory=lambda: [512])
    cnn: str = "nature"
    """Layout of the frame torso (:data:`~hybrid_torchrl.modules.CNN_LAYOUTS`)."""
    head: str = "joint"
    """How the action distribution is built (:data:`~hybrid_torchrl.modules.STUDENT_HEADS`):
    ``joint``, one softmax from the whole observation (the paper's network); ``factored``, rest
    or move from the frame stack and the move's direction from the last frame only
    (:class:`~hybrid_torchrl.modules.FactoredPolicyNet`)."""
    obs_key: str = "observation"

    def __post_init__(self) -> None:
        if not 0 <= self.alpha <= 1:
            raise ValueError(f"student.alpha must lie in [0, 1], got {self.alpha}")
        if self.temperature <= 0:
            raise ValueError(f"student.temperature must be > 0, got {self.temperature}")
        if not 0 <= self.dropout < 1:
            raise ValueError(f"student.dropout must lie in [0, 1), got {self.dropout}")
        for name in ("batch_size", "epochs", "train_size", "test_size"):
            if getattr(self, name) <= 0:
                raise ValueError(f"student.{name} must be > 0, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"student.lr must be > 0, got {self.lr}")
        if self.cnn not in CNN_LAYOUTS:
            raise ValueError(f"student.cnn must be one of {CNN_LAYOUTS}, got {self.cnn!r}")
        if self.head not in STUDENT_HEADS:
            raise ValueError(f"student.head must be one of {STUDENT_HEADS}, got {self.head!r}")


def _build_student(
    obs_shape: Sequence[int], n_actions: int, config: StudentConfig, rest_action: int | None
) -> TensorDictModule:
    return make_student(
        obs_shape,
        n_actions,
        obs_key=config.obs_key,
        hidden=config.hidden,
        dropout=config.dropout,
        cnn=config.cnn,
        head=config.head,
        rest_action=rest_action,
    )


def train_student(
    rl_expert: ExpertDataset | None,
    human: ExpertDataset | None,
    config: StudentConfig,
    out_dir: str | Path,
    *,
    n_actions: int,
    rest_action: int | None = None,
    seed: int = 0,
    device: str | torch.device = "cpu",
    logger: Logger | None = None,
    name: str = "student",
    progress: bool = True,
) -> TensorDictModule:
    """Trains a student with :class:`DistillMixLoss` and returns it (in eval mode).

    Each source is split into ``train_size`` / ``test_size`` transitions (the paper's 14,500 /
    1,500); every epoch ends with the test cross-entropy and accuracy on both test sets, written
    to ``out_dir/curve.csv`` and the logger (``eval/<name>/...``). A source whose weight is 0 may
    be ``None``. Resumes from ``out_dir/checkpoint.pt`` at the last finished epoch.
    ``rest_action`` (the game's rest or no-op action) is needed by ``config.head="factored"``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)

    # data: per-source train / test splits
    sources = {
        "rl_expert": rl_expert if config.alpha > 0 else None,
        "human": human if config.alpha < 1 else None,
    }
    train, test = {}, {}
    for source, dataset in sources.items():
        if dataset is None:
            continue
        needed = config.train_size + config.test_size
        if len(dataset) < needed:
            raise ValueError(
                f"the {source} dataset at {dataset.path} holds {len(dataset)} transitions; the "
                f"student needs train_size + test_size = {needed}"
            )
        train_part, test_part = dataset.split(
            test_size=config.test_size, train_size=config.train_size, seed=seed
        )
        train[source] = train_part.replay_buffer(config.batch_size)
        test[source] = test_part[:].to(device)
    if not train:
        raise ValueError("the student needs at least one of the rl_expert and human datasets")

    # network, loss, optimiser
    example = next(iter(test.values()))
    obs_shape = example[config.obs_key].shape[1:]
    student = _build_student(obs_shape, n_actions, config, rest_action).to(device)
    loss = DistillMixLoss(student, alpha=config.alpha, temperature=config.temperature)
    optimizer = torch.optim.Adam(loss.parameters(), lr=config.lr)

    first_epoch = 0
    checkpoint_file = out_dir / CHECKPOINT_FILE
    state = load_checkpoint(checkpoint_file)
    if state is not None:
        loss.load_state_dict(state["loss"])
        optimizer.load_state_dict(state["optimizer"])
        first_epoch = int(state["epoch"])
    curve_file = out_dir / "curve.csv"
    if first_epoch == 0:
        curve_file.write_text("epoch,source,test_cross_entropy,test_accuracy,train_loss\n")

    steps_per_epoch = max(1, config.train_size // config.batch_size)
    for epoch in range(first_epoch, config.epochs):
        student.train()
        total = 0.0
        bar = tqdm(
            range(steps_per_epoch),
            desc=f"{name} epoch {epoch + 1}/{config.epochs}",
            disable=not progress,
            leave=False,
        )
        for _ in bar:
            batch = TensorDict({s: rb.sample().to(device) for s, rb in train.items()}, [])
            out = loss(batch)
            objective = out["loss_distill"] + out["loss_imitation"]
            optimizer.zero_grad()
            objective.backward()
            optimizer.step()
            total += objective.item()

        rows = evaluate_student(student, test, temperature=config.temperature)
        with curve_file.open("a") as file:
            for source, (ce, accuracy) in rows.items():
                file.write(
                    f"{epoch + 1},{source},{ce:.6f},{accuracy:.6f},{total / steps_per_epoch:.6f}\n"
                )
                if logger is not None:
                    logger.log_scalar(
                        f"eval/{name}/{source}_test_cross_entropy", ce, step=epoch + 1
                    )
                    logger.log_scalar(
                        f"eval/{name}/{source}_test_accuracy", accuracy, step=epoch + 1
                    )
        save_checkpoint(
            checkpoint_file,
            {"loss": loss.state_dict(), "optimizer": optimizer.state_dict(), "epoch": epoch + 1},
        )

    torch.save(student.state_dict(), out_dir / STUDENT_FILE)
    write_config(out_dir, config)
    return student.eval()


@torch.no_grad()
def evaluate_student(
    student: TensorDictModule, test: dict[str, TensorDictBase], *, temperature: float
) -> dict[str, tuple[float, float]]:
    """Test cross-entropy and top-1 accuracy per source, with dropout off.

    On ``rl_expert`` states the target is the teacher's softened policy (from the stored
    ``"teacher_action_value"``) and the accuracy is the agreement with the teacher's argmax; on
    ``human`` states the target is the human's action.
    """
    was_training = student.training
    student.eval()
    rows = {}
    for source, data in test.items():
        logits = student(data.select(*student.in_keys))["logits"]
        if source == "rl_expert":
            values = data["teacher_action_value"]
            target = fn.temperature_softmax(values, temperature)
            ce = fn.soft_cross_entropy(logits, target).mean()
            accuracy = (logits.argmax(-1) == values.argmax(-1)).float().mean()
        else:
            actions = data["action"].reshape(-1).long()
            ce = fn.hard_cross_entropy(logits, actions).mean()
            accuracy = (logits.argmax(-1) == actions).float().mean()
        rows[source] = (ce.item(), accuracy.item())
    student.train(was_training)
    return rows


def load_student(
    env: EnvBase,
    out_dir: str | Path,
    config: StudentConfig | None = None,
    device: str | torch.device = "cpu",
    *,
    rest_action: int | None = None,
) -> TensorDictModule:
    """The trained student from ``out_dir/student.pt``, in eval mode (dropout off).

    Wrap it in :func:`~hybrid_torchrl.modules.student_policy` to play.

    Args:
        env: an env with the training data's specs: the observation shape is
            ``env.observation_spec[config.obs_key]`` without the env's batch dims, the number of
            actions ``env.action_spec``'s.
        out_dir: the folder :func:`train_student` wrote.
        config: the training config; defaults to ``out_dir/config.json``.
        device: where the student goes.
        rest_action: the game's rest (no-op) action, as it was in training. A student with
            ``head="factored"`` needs it; by default it is the one saved with its weights.

    Raises:
        FileNotFoundError: ``student.pt`` (or ``config.json``) is missing.
        ValueError: the env's specs do not fit the saved student, or ``rest_action`` differs
            from the one it was trained with.
    """
    weights, config = trained_run(
        out_dir, STUDENT_FILE, StudentConfig, config, trainer="train_student"
    )
    obs_shape = tuple(env.observation_spec[config.obs_key].shape[env.batch_dims :])
    n_actions = int(env.action_spec.space.n)
    if config.head == "factored" and rest_action is None:
        rest_action = FactoredPolicyNet.saved_rest_action(torch.load(weights, weights_only=True))
        if rest_action is None:
            raise ValueError(
                f"the factored student in {weights} was saved without its rest action; pass "
                "rest_action= (the game's rest or no-op action it was trained with)"
            )
    student = _build_student(obs_shape, n_actions, config, rest_action)
    fits = f"an env with {config.obs_key!r} of shape {obs_shape} and {n_actions} actions"
    return load_trained(student, weights, device, fits=fits)
