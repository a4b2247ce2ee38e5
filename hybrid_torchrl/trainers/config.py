"""Hydra configs of the reference pipelines: loading, overrides and validation at start.

Configs live in ``configs/<env>/<profile>.yaml``. They are composed with Hydra's compose API,
so any value can be overridden from the command line (``dqn.lr=1e-4``), then checked against a
typed schema: an unknown key, a wrong type or a value out of range fails before any work starts,
with a message naming the key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from hybrid_torchrl.trainers.dqn import DQNConfig
from hybrid_torchrl.trainers.stages import to_dict  # noqa: F401  (re-exported for callers)
from hybrid_torchrl.trainers.student import StudentConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
PROFILES = ("smoke", "cpu", "paper")
DEVICES = ("auto", "cpu", "cuda")
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb")


@dataclass
class EnvConfig:
    name: str = "apple"
    frame_size: int = 84
    frame_stack: int = 4
    game: dict[str, Any] = field(default_factory=dict)


@dataclass
class LoggerConfig:
    backend: str = "csv"

    def __post_init__(self) -> None:
        if self.backend not in LOGGER_BACKENDS:
            raise ValueError(
                f"logger.backend must be one of {LOGGER_BACKENDS}, got {self.backend!r}"
            )


@dataclass
class DataConfig:
    human_frames: int = 16_000
    rl_expert_frames: int = 16_000
    record_envs: int = 16

    def __post_init__(self) -> None:
        for name in ("human_frames", "rl_expert_frames", "record_envs"):
            if getattr(self, name) <= 0:
                raise ValueError(f"data.{name} must be > 0, got {getattr(self, name)}")


@dataclass
class EvaluationConfig:
    episodes: int = 400
    num_envs: int = 100
    clip_episodes: int = 2

    def __post_init__(self) -> None:
        for name in ("episodes", "num_envs"):
            if getattr(self, name) <= 0:
                raise ValueError(f"evaluation.{name} must be > 0, got {getattr(self, name)}")
        if self.clip_episodes < 0:
            raise ValueError(f"evaluation.clip_episodes must be >= 0, got {self.clip_episodes}")


@dataclass
class DiscreteRunConfig:
    """Everything one ``reproduce`` run of a discrete-action environment uses."""

    env: EnvConfig = field(default_factory=EnvConfig)
    seed: int = 0
    device: str = "auto"
    threads: int = 0
    """torch CPU threads (0: torch's default). Small networks on a busy machine run faster on one
    thread: OpenMP workers spinning against other processes cost more than they give."""
    needs_gpu: bool = False
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    data: DataConfig = field(default_factory=DataConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    student: StudentConfig = field(default_factory=StudentConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    profile: str = "cpu"

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")
        if self.device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {self.device!r}")
        needed = self.student.train_size + self.student.test_size
        for name in ("human_frames", "rl_expert_frames"):
            if getattr(self.data, name) < needed:
                raise ValueError(
                    f"data.{name} ({getattr(self.data, name)}) must be at least student.train_size"
                    f" + student.test_size ({needed})"
                )


def load_config(env: str, profile: str, overrides: list[str] | None = None) -> DiscreteRunConfig:
    """Composes ``configs/<env>/<profile>.yaml`` with ``overrides`` and validates it."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException

    if profile not in PROFILES:
        raise ValueError(f"profile must be one of {PROFILES}, got {profile!r}")
    config_dir = CONFIG_DIR / env
    if not (config_dir / f"{profile}.yaml").exists():
        raise ValueError(f"no config {config_dir / (profile + '.yaml')} for env {env!r}")
    try:
        with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
            raw = compose(config_name=profile, overrides=list(overrides or []))
    except HydraException as error:
        raise ValueError(f"bad config override: {error}") from error
    raw = OmegaConf.to_container(raw, resolve=True)
    raw["profile"] = profile
    try:
        schema = OmegaConf.structured(DiscreteRunConfig)
        merged = OmegaConf.merge(schema, raw)
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as error:
        raise ValueError(
            f"invalid {env}/{profile} config: {error.msg if hasattr(error, 'msg') else error}"
        ) from error
