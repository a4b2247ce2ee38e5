"""Where a run's config departs from the paper, or fills in what the paper leaves open.

Every setting the paper states (Tables I and III, sections IV-A to IV-C), and every choice it
leaves open that changes a result, is one :class:`PaperSetting` of :data:`PAPER_SETTINGS`. The
deviations table of a config (:func:`deviations`) lists each setting whose value differs from the
paper's (``departs``) and each one the paper does not state (``fills a gap``), with why: the
profile's own reason (its YAML's ``paper_departures:``), else the setting's source. It is
generated from the config, so it cannot drift from what ran; every report carries it, and
``hybrid-torchrl deviations ENV --profile P`` prints it (the README's tables are that output).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

__all__ = [
    "NOT_STATED",
    "NO_REASON",
    "PAPER_SETTINGS",
    "Deviation",
    "PaperSetting",
    "check_reasons",
    "deviations",
    "deviations_markdown",
    "deviations_table",
]

NOT_STATED = None
"""The ``paper`` value of a setting the paper leaves open."""

NO_REASON = "no reason given"
"""The ``why`` of a departure nobody explained: the shipped profiles have none (tested)."""


@dataclass(frozen=True)
class PaperSetting:
    """One setting as the paper gives it.

    Args:
        key: the dotted config path (``"dqn.lr"``); a setting the project has no option for
            has a plain name and a ``fixed`` value instead.
        name: the paper's name for it, with where it says so.
        paper: the paper's value; :data:`NOT_STATED` where the paper leaves it open.
        source: where this project's value comes from: for a setting the paper leaves open,
            or one fixed by the project's design.
        fixed: the project's value of a setting with no config option: a function of the
            config.
        source_value: the value ``source`` gives, where it gives one: a config with another
            value needs a reason of its own.
    """

    key: str
    name: str
    paper: Any
    source: str = ""
    fixed: Callable[[Any], Any] | None = None
    source_value: Any = NOT_STATED

    def value(self, config: Any) -> Any:
        if self.fixed is not None:
            return self.fixed(config)
        value = config
        for part in self.key.split("."):
            value = getattr(value, part)
        return value


@dataclass(frozen=True)
class Deviation:
    """One row of the deviations table."""

    name: str
    key: str
    paper: str
    ours: str
    kind: str
    """``"departs"`` (the paper states another value) or ``"fills a gap"`` (it states none)."""
    why: str


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return float(a) == float(b)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def _text(value: Any) -> str:
    if value is NOT_STATED:
        return "not stated"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float) and value.is_integer() and abs(value) >= 1000:
        return f"{int(value):,}"
    if isinstance(value, int):
        return f"{value:,}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_text(v) for v in value) + "]"
    return str(value)


def _discrete(game: str) -> tuple[PaperSetting, ...]:
    """Table I's column for ``game`` (``"apple"`` or ``"gopher"``), and section IV's students."""
    apple = game == "apple"

    def per_game(apple_value: Any, gopher_value: Any) -> Any:
        return apple_value if apple else gopher_value

    table = "Table I"
    return (
        PaperSetting("dqn.total_frames", f"Total frames T_play ({table})", per_game(8e6, 1.001e7)),
        PaperSetting("dqn.lr", f"DQN learning rate ({table})", per_game(1e-6, 1e-4)),
        PaperSetting("dqn.batch_size", f"DQN batch size ({table})", 32),
        PaperSetting("dqn.update_every", f"Update frequency ({table})", 4),
        PaperSetting("dqn.loss_function", f"Loss ({table}: MSE)", "l2"),
        PaperSetting("dqn.buffer_size", f"Replay memory ({table})", per_game(2e5, 1e6)),
        PaperSetting("dqn.learning_starts", f"Observed frames ({table})", per_game(4e5, 1e4)),
        PaperSetting("dqn.gamma", f"Discount rate ({table})", per_game(0.9, 0.99)),
        PaperSetting("dqn.eps_start", f"Initial exploration ({table})", 1.0),
        PaperSetting("dqn.eps_end", f"Final exploration ({table})", per_game(0.1, 0.01)),
        PaperSetting("dqn.eps_frames", f"Final exploration frame ({table})", per_game(4e6, 1e7)),
        PaperSetting(
            "frame_skip",
            f"Frame skip ({table})",
            4,
            source=per_game(
                "the Apple game advances one tick per action: its rules (10 ticks/s, apple "
                "lifetime 30 ticks) and the human proxy's reaction times are set in ticks, and "
                "calibrated with one tick per step (see `AppleGameConfig`)",
                "ale-py's frame skip",
            ),
            fixed=lambda config: per_game(1, 4),
        ),
        PaperSetting(
            "env.frame_stack",
            f"History length ({table})",
            4,
            source="the cell is unreadable in our copy of the paper; 4 is DQN's history length",
        ),
        PaperSetting("env.frame_size", f"Image size ({table})", 84),
        PaperSetting(
            "env.frame_padding",
            "Frame stack at an episode's start",
            NOT_STATED,
            source="copies of the first frame (torchrl's CatFrames default)",
            source_value="same",
        ),
        PaperSetting(
            "dqn.obs_key",
            "DQN observation (section IV: the game screen)",
            "observation",
        ),
        PaperSetting("dqn.double_dqn", "DQN targets (Algorithm 1: plain DQN)", False),
        PaperSetting("dqn.dueling", "DQN network head (Algorithm 1: one Q output)", False),
        PaperSetting("dqn.n_steps", "DQN target steps (Algorithm 1: one-step targets)", 1),
        PaperSetting(
            "dqn.num_envs",
            "Games stepped at once (Algorithm 1: one emulator)",
            1,
            source="batched games; frame counts are totals over the games",
        ),
        PaperSetting(
            "dqn.reward_clip",
            "DQN reward clipping",
            NOT_STATED,
            source=per_game(
                "none: the Apple game's rewards are 0 or 1",
                "DeepMind's Atari DQN clips the rewards the learner sees to [-1, 1]",
            ),
            source_value=per_game(0.0, 1.0),
        ),
        PaperSetting(
            "dqn.reward_scale",
            "DQN reward scaling",
            NOT_STATED,
            source=per_game(
                "none: the Apple game's rewards are 0 or 1",
                "none: the rewards are clipped instead (`dqn.reward_clip`)",
            ),
            source_value=1.0,
        ),
        PaperSetting(
            "dqn.max_grad_norm",
            "DQN gradient-norm clipping",
            NOT_STATED,
            source="Stable-Baselines3's DQN default (max_grad_norm = 10)",
            source_value=10.0,
        ),
        PaperSetting(
            "dqn.target_update_interval",
            "Target-network update interval",
            NOT_STATED,
            source="DeepMind's Nature DQN: 10,000 parameter updates",
            source_value=10_000,
        ),
        PaperSetting(
            "dqn.hidden",
            "DQN network",
            NOT_STATED,
            source="DeepMind's Nature DQN: its CNN and a 512-unit layer",
            source_value=[512],
        ),
        PaperSetting(
            "dqn.cnn",
            "DQN frame torso",
            NOT_STATED,
            source="DeepMind's Nature DQN CNN (used when the teacher sees frames)",
            source_value="nature",
        ),
        PaperSetting(
            "dqn.eval_every",
            "Teacher selection",
            NOT_STATED,
            source="0: the last network; else the best of greedy validation games every so "
            "many frames",
        ),
        PaperSetting(
            "data.human_frames",
            f"Human frames (section IV-{per_game('A', 'B')})",
            per_game(16_000, 55_000),
        ),
        PaperSetting(
            "data.rl_expert_frames",
            f"RL-expert frames (section IV-{per_game('A', 'B')})",
            per_game(16_000, 55_000),
        ),
        PaperSetting(
            "student.train_size",
            f"Student training set (section IV-{per_game('A', 'B')})",
            per_game(14_500, 50_000),
        ),
        PaperSetting(
            "student.test_size",
            f"Student test set (section IV-{per_game('A', 'B')})",
            per_game(1_500, 5_000),
        ),
        PaperSetting("student.lr", "Student learning rate (section IV-A)", 1e-4),
        PaperSetting("student.dropout", "Student dropout (section IV-A)", 0.5),
        PaperSetting("student.temperature", "Distillation temperature T (section IV-A)", 0.1),
        PaperSetting(
            "student.alpha",
            f"Trade-off alpha (section IV-{per_game('A', 'B')})",
            per_game(0.93, 0.8),
        ),
        PaperSetting(
            "student.batch_size",
            "Student batch size",
            NOT_STATED,
            source="DQN's batch size (Table I)",
            source_value=32,
        ),
        PaperSetting(
            "student.epochs",
            "Student epochs",
            NOT_STATED,
            source="this project's choice, not tuned to a result",
        ),
        PaperSetting(
            "student.hidden",
            "Student network",
            NOT_STATED,
            source="the DQN's Nature CNN and 512-unit layer",
            source_value=[512],
        ),
        PaperSetting(
            "student.cnn",
            "Student frame torso",
            NOT_STATED,
            source="DeepMind's Nature DQN CNN",
            source_value="nature",
        ),
        PaperSetting(
            "student.head",
            "Student action distribution",
            NOT_STATED,
            source="joint: one softmax over the actions from the whole frame stack, as the "
            "DQN network the student is built on",
            source_value="joint",
        ),
        PaperSetting(
            "evaluation.student_actions",
            "How the students act",
            NOT_STATED,
            source="greedy: the student's most likely action; sample: an action drawn from "
            "its softmax, the policy it was trained as",
        ),
        PaperSetting(
            "evaluation.episodes",
            "Evaluation episodes (Tables V, VI)",
            NOT_STATED,
            source="this project's choice",
        ),
        *_likeness(),
    )


def _likeness() -> tuple[PaperSetting, ...]:
    return (
        PaperSetting(
            "human_data",
            "Human demonstrations (section IV)",
            "people playing",
            source="a scripted human proxy (`human_proxy`) unless `--human PATH` names a "
            "person's recording: no person can play here",
            fixed=lambda config: "human proxy, or --human",
        ),
        PaperSetting(
            "human_likeness",
            "Human-likeness measure (section IV-D)",
            "people's blind test",
            source="a per-agent two-sample test against held-out human(-proxy) play "
            "(`identified_as_human_pct`); `hybrid-torchrl blindtest` runs the paper's test "
            "with people",
            fixed=lambda config: "two-sample test",
        ),
    )


def _torcs() -> tuple[PaperSetting, ...]:
    table = "Table III"
    return (
        PaperSetting("ddpg.total_frames", f"Total timesteps ({table})", 1e7),
        PaperSetting("ddpg.critic_lr", f"Critic learning rate ({table})", 1e-4),
        PaperSetting("ddpg.actor_lr", f"Actor learning rate ({table})", 1e-3),
        PaperSetting("ddpg.epoch_cycles", f"Epoch cycles ({table})", 20),
        PaperSetting("ddpg.train_steps", f"Train steps ({table})", 50),
        PaperSetting("ddpg.rollout_steps", f"Rollout steps ({table})", 100),
        PaperSetting("ddpg.buffer_size", f"Replay memory ({table})", 1e6),
        PaperSetting("ddpg.gamma", f"Discount rate ({table})", 0.99),
        PaperSetting("ddpg.n_steps", "DDPG critic target steps (Algorithm 2: one-step targets)", 1),
        PaperSetting(
            "ddpg.tau",
            f"Target network update tau ({table}: 10)",
            NOT_STATED,
            source="Table III's 10 is no valid soft-update rate; OpenAI Baselines' DDPG "
            "default 0.01 (see `DDPGConfig`)",
            source_value=0.01,
        ),
        PaperSetting(
            "ddpg.batch_size",
            "DDPG batch size",
            NOT_STATED,
            source="OpenAI Baselines' DDPG default",
            source_value=64,
        ),
        PaperSetting(
            "ddpg.eval_every",
            "DDPG teacher selection",
            NOT_STATED,
            source="0: the last actor; else the best of greedy validation races every so many "
            "frames",
        ),
        PaperSetting(
            "ddpg.eval_episodes",
            "DDPG validation races per selection",
            NOT_STATED,
            source="greedy races per validation, each with its own placement of the parked "
            "cars; the best mean picks the teacher",
        ),
        PaperSetting(
            "ddpg.noise",
            "DDPG exploration noise",
            NOT_STATED,
            source="Ornstein-Uhlenbeck noise, as in DDPG's paper",
            source_value="ou",
        ),
        PaperSetting(
            "gail",
            "GAIL and hybrid hyperparameters (Table IV)",
            NOT_STATED,
            source="Table IV is empty in our copy of the paper: OpenAI Baselines' GAIL "
            "defaults (its TRPO values for the TRPO step, its ppo1 values for PPO)",
            fixed=lambda config: "Baselines' defaults",
        ),
        PaperSetting(
            "gail.policy_update", "GAIL policy step (Algorithm 3, step 6: the TRPO rule)", "trpo"
        ),
        PaperSetting(
            "gail.total_frames",
            "GAIL and hybrid training steps, each",
            NOT_STATED,
            source="OpenAI Baselines' GAIL default (run_mujoco.py: num_timesteps 5e6)",
            source_value=5e6,
        ),
        PaperSetting(
            "gail.frames_per_batch",
            "GAIL steps per policy batch",
            NOT_STATED,
            source="OpenAI Baselines' GAIL default (timesteps_per_batch)",
            source_value=1024,
        ),
        PaperSetting(
            "gail.g_step",
            "GAIL policy steps per discriminator step",
            NOT_STATED,
            source="OpenAI Baselines' GAIL default",
            source_value=3,
        ),
        PaperSetting(
            "gail.d_step",
            "GAIL discriminator minibatches per discriminator step",
            NOT_STATED,
            source="OpenAI Baselines' GAIL default",
            source_value=1,
        ),
        PaperSetting(
            "gail.normalize_observations",
            "GAIL observation filter",
            NOT_STATED,
            source="OpenAI Baselines' GAIL: running mean and std of the observations in front "
            "of the policy and value (clipped to +-5, mlp_policy.py ob_rms) and of the "
            "discriminator (adversary.py obs_rms)",
            source_value=True,
        ),
        PaperSetting(
            "gail.adversary_activation",
            "GAIL discriminator hidden activation",
            NOT_STATED,
            source="OpenAI Baselines' GAIL (adversary.py: tanh hidden layers)",
            source_value="tanh",
        ),
        PaperSetting(
            "gail.weight_init",
            "GAIL initial weights",
            NOT_STATED,
            source="OpenAI Baselines' GAIL: normc policy and value (mlp_policy.py, the action "
            "mean's layer at 0.01), Glorot-uniform discriminator (adversary.py's "
            "fully_connected), zero biases",
            source_value="baselines",
        ),
        PaperSetting(
            "gail.policy_distribution",
            "GAIL policy's action distribution",
            NOT_STATED,
            source="OpenAI Baselines' GAIL, which the authors ran: its MlpPolicy is a diagonal "
            "Gaussian on the raw action (DiagGaussianPdType), whose draws go to the env and the "
            "discriminator as they are and are clipped by the env; mode: the mean, clipped. "
            "tanh_normal: torchrl's TanhNormal, every draw inside the bounds",
            source_value="normal",
        ),
        PaperSetting("hybrid_alpha", "Trade-off alpha (section IV-C)", 0.5),
        PaperSetting(
            "obstacles",
            "Obstacles (section IV-C: stationary bots)",
            "stationary bots",
            fixed=lambda config: "stationary bots" if config.env.obstacles > 0 else "none",
        ),
        PaperSetting(
            "env.obstacles",
            "Parked cars on the track",
            NOT_STATED,
            source="3 parked cars (robots holding the brake) ahead of the car, on the left and "
            "right thirds of the track",
            source_value=3,
        ),
        PaperSetting(
            "env.obstacle_jitter",
            "Where the parked cars stand",
            NOT_STATED,
            source="drawn per episode from the env's seed: which side the first car stands on, "
            "gaps within 1 +- 0.5 of 80 and 160 m; recording, validation and evaluation seeds "
            "apart, so evaluation episodes are none of the recorded ones",
            source_value=0.5,
        ),
        PaperSetting(
            "env.teacher_start_spread",
            "Where the DDPG teacher's training races start",
            NOT_STATED,
            source="at the one place every race starts (the parked cars ahead of it)",
            source_value=0.0,
        ),
        PaperSetting(
            "env.max_episode_seconds", "Demonstration episode length (section IV-C)", 60.0
        ),
        PaperSetting(
            "env.training_episode_seconds",
            "Length of the races DDPG, GAIL and the hybrid train on (s)",
            NOT_STATED,
            source="the demonstrations' 60 s",
            fixed=lambda config: config.env.training_seconds,
            source_value=60.0,
        ),
        PaperSetting("data.human_episodes", "Human episodes (section IV-C)", 220),
        PaperSetting(
            "env.action_repeat",
            "Simulator ticks per action",
            NOT_STATED,
            source="one tick per step, as gym_torcs",
            source_value=1,
        ),
        PaperSetting(
            "evaluation.student_actions",
            "How the students act",
            NOT_STATED,
            source="OpenAI Baselines' GAIL, which the authors ran, evaluates its policy "
            "deterministically (gail/run_mujoco.py: stochastic_policy=False): greedy is the "
            "policy's mean, clipped to the bounds (tanh(loc), its median, for a tanh-Gaussian); "
            "sample: an action drawn from it",
            source_value="greedy",
        ),
        PaperSetting(
            "evaluation.episodes",
            "Evaluation episodes (section V-C)",
            NOT_STATED,
            source="this project's choice",
        ),
        *_likeness(),
    )


PAPER_SETTINGS: dict[str, tuple[PaperSetting, ...]] = {
    "apple": _discrete("apple"),
    "gopher": _discrete("gopher"),
    "torcs": _torcs(),
}
"""Per env, every setting the paper states or leaves open that changes a result."""


def check_reasons(env: str, reasons: Mapping[str, Any], where: str) -> dict[str, str]:
    """A profile's ``paper_departures:``, checked: keys must be settings of ``env``.

    Raises:
        ValueError: a key is no setting of :data:`PAPER_SETTINGS` for ``env``, or a reason is
            not a non-empty string.
    """
    known = {setting.key for setting in PAPER_SETTINGS[env]}
    if not isinstance(reasons, Mapping):
        raise ValueError(f"{where}: paper_departures must map setting keys to reasons")
    for key, reason in reasons.items():
        if key not in known:
            raise ValueError(
                f"{where}: paper_departures names {key!r}, which is no setting of the paper's "
                f"{env} experiment; expected one of {sorted(known)}"
            )
        if not isinstance(reason, str) or not reason.strip():
            raise ValueError(f"{where}: paper_departures[{key!r}] must be a non-empty reason")
    return dict(reasons)


def deviations(
    env: str,
    config: Any,
    reasons: Mapping[str, str] | None = None,
    profile_config: Any | None = None,
) -> list[Deviation]:
    """The rows of ``config``'s deviations table.

    Args:
        env: ``"apple"``, ``"gopher"`` or ``"torcs"``.
        config: the run's config.
        reasons: why the profile departs, by setting key (the profile's ``paper_departures:``).
        profile_config: the profile's config without the run's command-line overrides; a
            setting whose value differs from it is marked as set on the command line.
    """
    reasons = dict(reasons or {})
    rows = []
    for setting in PAPER_SETTINGS[env]:
        ours = setting.value(config)
        stated = setting.paper is not NOT_STATED
        if stated and _same(ours, setting.paper):
            continue
        overridden = (
            profile_config is not None
            and setting.fixed is None
            and not _same(setting.value(profile_config), ours)
        )
        source_applies = setting.source_value is NOT_STATED or _same(ours, setting.source_value)
        if overridden:
            why = "set on the command line"
        elif setting.key in reasons:
            why = reasons[setting.key]
        elif setting.source and source_applies:
            why = setting.source
        else:
            why = NO_REASON
        rows.append(
            Deviation(
                name=setting.name,
                key=setting.key if setting.fixed is None else "",
                paper=_text(setting.paper),
                ours=_text(ours),
                kind="departs" if stated else "fills a gap",
                why=why,
            )
        )
    return rows


def deviations_markdown(rows: list[Deviation], *, profile: str) -> list[str]:
    """The report's section: a sentence and the table."""
    return [
        f"Every setting where profile `{profile}` departs from the paper (`departs`), or fills "
        "in what the paper leaves open (`fills a gap`), with why. Settings that match the paper "
        "are not listed. `hybrid-torchrl deviations ENV --profile P` prints this table.",
        "",
        *deviations_table(rows),
    ]


def deviations_table(rows: list[Deviation]) -> list[str]:
    """Markdown lines: one row per :class:`Deviation`."""
    lines = [
        "| setting | config key | paper | this run | | why |",
        "|---|---|---|---|---|---|",
    ]
    for row in rows:
        key = f"`{row.key}`" if row.key else "–"
        lines.append(f"| {row.name} | {key} | {row.paper} | {row.ours} | {row.kind} | {row.why} |")
    return lines
