"""Hydra configs of the reference chains: loading, overrides and validation at start.

Configs ship inside the package, in ``hybrid_torchrl/experiments/configs/<env>/<profile>.yaml``.
They are composed with Hydra's compose API, so any value can be overridden from the command line
(``dqn.lr=1e-4``), then checked against a typed schema: an unknown key, a wrong type or a value
out of range fails before any work starts, with a message naming the key.

Every run has the fields of :class:`RunConfig` (seed, device, logger, collector, judge,
evaluation); :class:`DiscreteRunConfig` (Apple game, Gopher: a DQN teacher and DistillMixLoss
students) and :class:`ContinuousRunConfig` (TORCS: a DDPG teacher and MixedGAILLoss students)
add their env, data and algorithm sections.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from hybrid_torchrl.algorithms.ddpg import DDPGConfig
from hybrid_torchrl.algorithms.dqn import DQNConfig
from hybrid_torchrl.algorithms.gail import GAILConfig
from hybrid_torchrl.algorithms.student import StudentConfig
from hybrid_torchrl.collectors import CollectorConfig
from hybrid_torchrl.experiments.deviations import Deviation, check_reasons, deviations
from hybrid_torchrl.modules import STUDENT_ACTIONS

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
PROFILES = ("smoke", "cpu", "paper")
DEVICES = ("auto", "cpu", "cuda")
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb")


def to_dict(config: Any) -> dict[str, Any]:
    """A config dataclass as plain containers."""
    return OmegaConf.to_container(OmegaConf.structured(config), resolve=True)


def _positive(section: str, config: Any, *names: str) -> None:
    for name in names:
        if getattr(config, name) <= 0:
            raise ValueError(f"{section}.{name} must be > 0, got {getattr(config, name)}")


@dataclass
class LoggerConfig:
    backend: str = "csv"

    def __post_init__(self) -> None:
        if self.backend not in LOGGER_BACKENDS:
            raise ValueError(
                f"logger.backend must be one of {LOGGER_BACKENDS}, got {self.backend!r}"
            )


@dataclass
class JudgeConfig:
    """The human-likeness judge (human(-proxy) vs RL-teacher recordings)."""

    window: int = 16
    """Steps per judged window (1.6 s of the Apple game at 10 steps per second)."""
    epochs: int = 20

    def __post_init__(self) -> None:
        _positive("judge", self, "window", "epochs")


@dataclass
class C2STConfig:
    """The per-agent classifier two-sample test of human-likeness
    (:mod:`hybrid_torchrl.evaluation.two_sample`); its windows are ``judge.window`` steps."""

    holdout: float = 0.3
    """Share of the human(-proxy) episodes held out as the human row; the rest is the
    reference every agent is tested against."""
    folds: int = 5
    permutations: int = 99
    """Label permutations of the p-value (its smallest value is 1 / (1 + permutations))."""
    bootstrap: int = 200
    """Bootstrap resamples of the interval, each a whole cross-validation."""
    max_windows_per_episode: int = 64
    control_episodes: int = 20
    """Evaluation episodes of each control agent (uniformly random, always resting)."""

    def __post_init__(self) -> None:
        if not 0 < self.holdout < 1:
            raise ValueError(f"c2st.holdout must lie in (0, 1), got {self.holdout}")
        if self.folds < 2:
            raise ValueError(f"c2st.folds must be >= 2, got {self.folds}")
        if self.permutations < 0:
            raise ValueError(f"c2st.permutations must be >= 0, got {self.permutations}")
        _positive("c2st", self, "bootstrap", "max_windows_per_episode", "control_episodes")


@dataclass
class EvaluationConfig:
    """The evaluation episodes every agent plays, on the same games."""

    episodes: int = 400
    num_envs: int = 100
    clip_episodes: int = 2
    """Episodes per agent recorded with frames a person can judge, for blind-test clips (envs
    whose rollouts cannot be rendered from their state)."""
    footage_seconds: float | None = None
    """Seconds of play per footage episode; ``None``: the task's own (a minute of Gopher)."""
    student_actions: str = "greedy"
    """How the students act when they play: their most likely action (``"greedy"``: the argmax
    of a discrete student's logits, a continuous student's median action) or an action drawn
    from their policy (``"sample"``), the policy pi(a|s) they were trained as."""

    def __post_init__(self) -> None:
        _positive("evaluation", self, "episodes", "num_envs")
        if self.clip_episodes < 0:
            raise ValueError(f"evaluation.clip_episodes must be >= 0, got {self.clip_episodes}")
        if self.footage_seconds is not None and not self.footage_seconds > 0:
            raise ValueError(
                f"evaluation.footage_seconds must be > 0 or null, got {self.footage_seconds}"
            )
        if self.student_actions not in STUDENT_ACTIONS:
            raise ValueError(
                f"evaluation.student_actions must be one of {STUDENT_ACTIONS}, got "
                f"{self.student_actions!r}"
            )


@dataclass
class ResourceConfig:
    """What one seed's chain asks of a Ray cluster (``reproduce --seeds ... --backend ray``)."""

    cpus: float = 1.0
    gpus: float = 0.0

    def __post_init__(self) -> None:
        if not self.cpus > 0 or self.gpus < 0:
            raise ValueError(
                f"resources need cpus > 0 and gpus >= 0, got cpus={self.cpus}, gpus={self.gpus}"
            )


@dataclass
class RunConfig:
    """What every ``reproduce`` run has, whatever its env."""

    seed: int = 0
    device: str = "auto"
    threads: int = 0
    """torch CPU threads (0: torch's default). Small networks on a busy machine run faster on one
    thread: OpenMP workers spinning against other processes cost more than they give."""
    parallel_stages: int = 1
    """Stages of the chain run at once, each in a process of its own, where their inputs allow
    (the IL-only student beside the teacher, say); 1: one after another. Every stage seeds
    itself, so the results are the same either way."""
    needs_gpu: bool = False
    compute_note: str = ""
    """What the profile costs where it is costly ("days on 2 CPU cores"): printed at the start
    and in the report."""
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    collector: CollectorConfig = field(default_factory=CollectorConfig)
    """How the collector-based trainers (DQN, DDPG, GAIL) collect: single | multiprocess | ray."""
    judge: JudgeConfig = field(default_factory=JudgeConfig)
    c2st: C2STConfig = field(default_factory=C2STConfig)
    resources: ResourceConfig = field(default_factory=ResourceConfig)
    profile: str = "cpu"

    def __post_init__(self) -> None:
        if self.threads < 0:
            raise ValueError(f"threads must be >= 0, got {self.threads}")
        if self.parallel_stages < 1:
            raise ValueError(f"parallel_stages must be >= 1, got {self.parallel_stages}")
        if self.device not in DEVICES:
            raise ValueError(f"device must be one of {DEVICES}, got {self.device!r}")


@dataclass
class GameEnvConfig:
    name: str = "apple"
    frame_size: int = 84
    frame_stack: int = 4
    frame_padding: str = "same"
    """What fills the students' frame stack at an episode's start: copies of the first frame
    (``"same"``) or blank frames (``"zeros"``; the Apple game only: ale-py stacks Gopher's)."""
    game: dict[str, Any] = field(default_factory=dict)
    teacher_game: dict[str, Any] = field(default_factory=dict)
    """Game options that only the DQN teacher's training env takes, on top of ``game`` (e.g.
    DeepMind's lost-life-is-terminal for Atari training). Recording and evaluation use ``game``."""

    def __post_init__(self) -> None:
        _positive("env", self, "frame_size", "frame_stack")
        if self.frame_padding not in ("same", "zeros"):
            raise ValueError(
                f"env.frame_padding must be 'same' or 'zeros', got {self.frame_padding!r}"
            )


@dataclass
class DataConfig:
    """How many transitions each expert records."""

    human_frames: int = 16_000
    rl_expert_frames: int = 16_000
    record_envs: int = 16

    def __post_init__(self) -> None:
        _positive("data", self, "human_frames", "rl_expert_frames", "record_envs")


@dataclass
class DiscreteRunConfig(RunConfig):
    """A run of a discrete-action game: DQN teacher, IL and hybrid DistillMixLoss students."""

    env: GameEnvConfig = field(default_factory=GameEnvConfig)
    data: DataConfig = field(default_factory=DataConfig)
    dqn: DQNConfig = field(default_factory=DQNConfig)
    student: StudentConfig = field(default_factory=StudentConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.dqn.num_envs % self.collector.num_workers:
            raise ValueError(
                f"dqn.num_envs ({self.dqn.num_envs}) must be a multiple of collector.num_workers "
                f"({self.collector.num_workers}): each worker steps an equal share"
            )
        needed = self.student.train_size + self.student.test_size
        for name in ("human_frames", "rl_expert_frames"):
            if getattr(self.data, name) < needed:
                raise ValueError(
                    f"data.{name} ({getattr(self.data, name)}) must be at least student.train_size"
                    f" + student.test_size ({needed})"
                )


@dataclass
class TorcsEnvConfig:
    """The race every stage drives (:class:`~hybrid_torchrl.envs.torcs.TorcsEnv` arguments)."""

    name: str = "torcs"
    track: str = "g-track-1"
    car: str = "car1-trb1"
    obstacles: int = 3
    """Parked cars standing on the track ahead of the car (0-9), placed anew each episode from
    the env's seed (:func:`~hybrid_torchrl.envs.torcs.race.obstacle_grid`)."""
    obstacle_spacing: float = 80.0
    """Mean metres between consecutive parked cars."""
    obstacle_jitter: float = 0.5
    """How far each episode's gaps may stray from their mean, in ``[0, 1)``."""
    teacher_start_spread: float = 0.0
    """Metres: the DDPG teacher's training races (not its validation races, the recordings or
    the evaluation) start further back along the track by a distance drawn per episode in
    ``[0, teacher_start_spread]``, the parked cars moving with the car
    (:class:`~hybrid_torchrl.envs.torcs.TorcsEnv`'s ``start_spread``); 0: every race starts at
    the same place."""
    max_episode_seconds: float = 60.0
    """Simulated seconds per episode while recording and training (the paper's 60 s)."""
    training_episode_seconds: float | None = None
    """Simulated seconds of the races the agents train on (the DDPG teacher, GAIL and the
    hybrid); None: ``max_episode_seconds``, the recordings' length. The agents are evaluated on
    ``evaluation.max_episode_seconds`` (a lap), and a training race shorter than that never
    takes them through the end of the lap."""
    action_repeat: int = 1
    """Simulator ticks (about 0.021 s each) per agent step."""
    offtrack_seconds: float | None = 0.5
    reverse_seconds: float | None = 0.2
    stuck_seconds: float | None = 5.0
    stuck_distance: float = 2.0

    @property
    def training_seconds(self) -> float:
        """The training races' length: ``training_episode_seconds``, else the recordings'."""
        return self.training_episode_seconds or self.max_episode_seconds

    def __post_init__(self) -> None:
        if self.name != "torcs":
            raise ValueError(f"env.name must be 'torcs' for this schema, got {self.name!r}")
        if isinstance(self.obstacles, bool) or not 0 <= self.obstacles <= 9:
            raise ValueError(f"env.obstacles must be an int in [0, 9], got {self.obstacles!r}")
        if not 0.0 <= self.obstacle_jitter < 1.0:
            raise ValueError(f"env.obstacle_jitter must be in [0, 1), got {self.obstacle_jitter!r}")
        if not self.teacher_start_spread >= 0.0:
            raise ValueError(
                f"env.teacher_start_spread must be >= 0 m, got {self.teacher_start_spread!r}"
            )
        if not self.max_episode_seconds > 0:
            raise ValueError(f"env.max_episode_seconds must be > 0, got {self.max_episode_seconds}")
        if self.training_episode_seconds is not None and not self.training_episode_seconds > 0:
            raise ValueError(
                "env.training_episode_seconds must be > 0 or null, got "
                f"{self.training_episode_seconds!r}"
            )
        if self.action_repeat < 1:
            raise ValueError(f"env.action_repeat must be >= 1, got {self.action_repeat}")
        for name in ("offtrack_seconds", "reverse_seconds", "stuck_seconds"):
            value = getattr(self, name)
            if value is not None and not value > 0:
                raise ValueError(f"env.{name} must be > 0 or null, got {value}")


@dataclass
class DemonstrationConfig:
    """How many episodes each expert records, and the human(-proxy) test split."""

    human_episodes: int = 220
    """The paper recorded 220 human episodes of 60 s."""
    rl_expert_episodes: int = 220
    record_envs: int = 1
    human_test_fraction: float = 0.1
    """Share of the human(-proxy) transitions held out from GAIL and the hybrid, on which the
    report measures action MSE and log-likelihood."""

    def __post_init__(self) -> None:
        _positive("data", self, "human_episodes", "rl_expert_episodes", "record_envs")
        if not 0 < self.human_test_fraction < 1:
            raise ValueError(
                f"data.human_test_fraction must lie in (0, 1), got {self.human_test_fraction}"
            )


@dataclass
class DrivingEvaluationConfig(EvaluationConfig):
    """The evaluation episodes every agent drives."""

    episodes: int = 20
    num_envs: int = 1
    clip_episodes: int = 0
    max_episode_seconds: float = 120.0
    """Longer than the 60 s training episodes so that a lap (about 2 km on g-track-1) can end."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.max_episode_seconds > 0:
            raise ValueError(
                f"evaluation.max_episode_seconds must be > 0, got {self.max_episode_seconds}"
            )


@dataclass
class ContinuousRunConfig(RunConfig):
    """A ``reproduce torcs`` run: DDPG teacher, GAIL and hybrid MixedGAILLoss students."""

    env: TorcsEnvConfig = field(default_factory=TorcsEnvConfig)
    human_proxy: dict[str, Any] = field(default_factory=dict)
    """Changes to the human proxy's :class:`~hybrid_torchrl.envs.torcs.DriverParams`."""
    data: DemonstrationConfig = field(default_factory=DemonstrationConfig)
    ddpg: DDPGConfig = field(default_factory=DDPGConfig)
    gail: GAILConfig = field(default_factory=GAILConfig)
    hybrid_alpha: float = 0.5
    """Weight of the RL expert in the hybrid's discriminator (Eq. (1)); GAIL uses 0."""
    evaluation: DrivingEvaluationConfig = field(default_factory=DrivingEvaluationConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0 < self.hybrid_alpha < 1:
            raise ValueError(
                f"hybrid_alpha must lie in (0, 1) (0 is GAIL, 1 imitates the RL expert alone), "
                f"got {self.hybrid_alpha}"
            )


SCHEMAS: dict[str, type[RunConfig]] = {
    "apple": DiscreteRunConfig,
    "gopher": DiscreteRunConfig,
    "torcs": ContinuousRunConfig,
}
"""The schema of each env's configs."""


def load_config(env: str, profile: str, overrides: list[str] | None = None) -> RunConfig:
    """Composes ``configs/<env>/<profile>.yaml`` with ``overrides`` and validates it against the
    env's schema (:data:`SCHEMAS`)."""
    return _load_profile(env, profile, overrides)[0]


def paper_departures(env: str, profile: str) -> dict[str, str]:
    """Why ``profile`` departs from the paper, by setting key: its YAML's ``paper_departures:``
    (checked against :data:`~hybrid_torchrl.experiments.deviations.PAPER_SETTINGS`)."""
    return _load_profile(env, profile, None)[1]


def config_deviations(env: str, config: RunConfig) -> list[Deviation]:
    """The deviations table of ``config``, a run of ``env``'s profile ``config.profile``: a
    value that differs from the profile's own is marked as set on the command line."""
    profile_config, reasons = _load_profile(env, config.profile, None)
    return deviations(env, config, reasons, profile_config)


def _load_profile(
    env: str, profile: str, overrides: list[str] | None
) -> tuple[RunConfig, dict[str, str]]:
    """The validated config of ``profile`` with ``overrides``, and its ``paper_departures:``."""
    raw = _compose(env, profile, overrides)
    reasons = check_reasons(env, raw.pop("paper_departures", None) or {}, f"{env}/{profile}")
    raw["profile"] = profile
    return _validated(env, raw, f"{env}/{profile}"), reasons


def _compose(env: str, profile: str, overrides: list[str] | None) -> dict[str, Any]:
    from hydra import compose, initialize_config_dir
    from hydra.errors import HydraException

    if env not in SCHEMAS:
        raise ValueError(f"env must be one of {sorted(SCHEMAS)}, got {env!r}")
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
    return OmegaConf.to_container(raw, resolve=True)


def load_run_config(file: str | Path) -> RunConfig:
    """The validated config a run folder's ``config.yaml`` holds.

    Raises:
        FileNotFoundError: there is no such file.
        ValueError: it names no known env or does not fit its env's schema.
    """
    file = Path(file)
    if not file.is_file():
        raise FileNotFoundError(f"{file.parent} is not a run folder: it has no {file.name}")
    raw = OmegaConf.to_container(OmegaConf.load(file), resolve=True)
    env = raw.get("env", {}).get("name") if isinstance(raw, dict) else None
    if env not in SCHEMAS:
        raise ValueError(f"{file}: env.name must be one of {sorted(SCHEMAS)}, got {env!r}")
    return _validated(env, raw, str(file))


def _validated(env: str, raw: dict[str, Any], where: str) -> RunConfig:
    try:
        merged = OmegaConf.merge(OmegaConf.structured(SCHEMAS[env]), raw)
        return OmegaConf.to_object(merged)
    except OmegaConfBaseException as error:
        raise ValueError(
            f"invalid {where} config: {error.msg if hasattr(error, 'msg') else error}"
        ) from error
