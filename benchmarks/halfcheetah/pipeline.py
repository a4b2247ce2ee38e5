r"""hybrid-torchrl's side of the HalfCheetah GAIL benchmark: expert, human proxy, datasets, GAIL.

Stages, all on gymnasium's ``HalfCheetah-v5`` through torchrl's :class:`~torchrl.envs.GymWrapper`:

1. **RL expert**: torchrl DDPG (:func:`hybrid_torchrl.algorithms.ddpg.train_ddpg`: DDPGLoss, a
   torchrl Collector and replay buffer), checkpointed in its folder; its deterministic rollouts
   are recorded as an :class:`~hybrid_torchrl.data.ExpertDataset` with source ``rl_expert``.
2. **Human proxy**: a deliberately different, weaker controller built on the expert (it decides
   only every ``decision_every`` steps from what it saw then, so it reacts late and holds its
   actions; it pushes with a weaker ``gain`` and adds Gaussian motor noise), recorded with source
   ``human_proxy``. It is a scripted stand-in, never labelled ``human``.
3. **GAIL**: :func:`hybrid_torchrl.algorithms.gail.train_gail` (MixedGAILLoss discriminator, PPO by
   torchrl's ClipPPOLoss on the discriminator reward) for each alpha on a fixed frame budget.
4. **Evaluation**: mean return over episodes, expert-normalised as
   :math:`(R - R_\mathrm{random}) / (R_\mathrm{expert} - R_\mathrm{random})`.

:func:`export_transitions` writes a dataset as a plain ``.npz`` that the ``imitation`` side
(``imitation_gail.py``, in its own virtual environment) reads without importing hybrid_torchrl.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import (
    EnvBase,
    ExplorationType,
    GymWrapper,
    InitTracker,
    set_exploration_type,
)
from torchrl.record.loggers import Logger

from halfcheetah.replay import replay_actions
from hybrid_torchrl.algorithms.ddpg import DDPGConfig, train_ddpg
from hybrid_torchrl.algorithms.gail import GAILConfig, train_gail
from hybrid_torchrl.data import ExpertDataset, record_episodes
from hybrid_torchrl.modules import deterministic_policy

__all__ = [
    "ENV_ID",
    "Budget",
    "HumanProxyPolicy",
    "evaluate",
    "export_transitions",
    "gail_config",
    "imitation_policy",
    "make_env",
    "normalised_return",
    "parse_alphas",
    "record_human_proxy",
    "record_rl_expert",
    "compare_replays",
    "replay_check",
    "run_gail",
    "train_expert",
]

ENV_ID = "HalfCheetah-v5"
Policy = Callable[[TensorDictBase], TensorDictBase]


@dataclass
class Budget:
    """Every budget of one benchmark run (environment steps count single env transitions).

    Attributes:
        expert_steps: DDPG expert training steps.
        expert_warmup: of those, steps with uniformly random actions before learning starts.
        expert_hidden: hidden layer sizes of the DDPG actor and critic.
        demo_episodes: episodes recorded from each of the expert and the human proxy.
        gail_steps: environment steps of each GAIL training (ours and imitation's), rounded down
            to a whole number of discriminator rounds (``g_step * frames_per_batch``).
        frames_per_batch: PPO batch (imitation: ``n_steps``).
        eval_episodes: evaluation episodes per policy.
        episode_steps: the time limit of every episode (HalfCheetah's own is 1000).
        alphas: the MixedGAILLoss alphas to train.
        seed: seed of everything.
        g_step: PPO batches per discriminator update (OpenAI Baselines' GAIL default 3).
    """

    expert_steps: int = 40_000
    expert_warmup: int = 5_000
    expert_hidden: list[int] = field(default_factory=lambda: [128, 128])
    demo_episodes: int = 10
    gail_steps: int = 98_304
    frames_per_batch: int = 1024
    eval_episodes: int = 10
    episode_steps: int = 1000
    alphas: list[float] = field(default_factory=lambda: [0.0, 0.5, 1.0])
    seed: int = 0
    g_step: int = 3

    def __post_init__(self) -> None:
        for name in (
            "expert_steps",
            "demo_episodes",
            "gail_steps",
            "frames_per_batch",
            "eval_episodes",
            "episode_steps",
            "g_step",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not 0 <= self.expert_warmup < self.expert_steps:
            raise ValueError(
                f"expert_warmup must lie in [0, expert_steps={self.expert_steps}), "
                f"got {self.expert_warmup}"
            )
        if self.gail_steps < self.round_frames:
            raise ValueError(
                f"gail_steps must be at least one discriminator round, g_step * "
                f"frames_per_batch = {self.round_frames}, got {self.gail_steps}"
            )
        if not self.expert_hidden or any(
            isinstance(s, bool) or not isinstance(s, int) or s <= 0 for s in self.expert_hidden
        ):
            raise ValueError(
                f"expert_hidden must be a non-empty list of positive ints, got {self.expert_hidden}"
            )
        self.alphas = parse_alphas(self.alphas)

    @property
    def round_frames(self) -> int:
        """Environment steps between two discriminator updates."""
        return self.g_step * self.frames_per_batch

    @property
    def gail_frames(self) -> int:
        """The GAIL budget actually run: ``gail_steps`` rounded down to whole rounds."""
        return (self.gail_steps // self.round_frames) * self.round_frames


def parse_alphas(values: str | Sequence[float]) -> list[float]:
    """Alphas from ``"0,0.5,1"`` or a list; each must lie in ``[0, 1]`` and appear once.

    Raises:
        ValueError: naming the bad value.
    """
    if isinstance(values, str):
        parts = [part.strip() for part in values.split(",") if part.strip()]
        try:
            alphas = [float(part) for part in parts]
        except ValueError:
            raise ValueError(
                f"alphas must be comma-separated numbers in [0, 1], got {values!r}"
            ) from None
    else:
        alphas = [float(value) for value in values]
    if not alphas:
        raise ValueError(f"alphas must name at least one alpha in [0, 1], got {values!r}")
    for alpha in alphas:
        if not (math.isfinite(alpha) and 0.0 <= alpha <= 1.0):
            raise ValueError(f"each alpha must lie in [0, 1], got {alpha}")
    if len(set(alphas)) != len(alphas):
        raise ValueError(f"alphas must not repeat, got {alphas}")
    return alphas


class _Float32Observation(gym.ObservationWrapper):
    """Float32 observations and observation space (the bounds cast too, so gymnasium does not
    warn about casting them)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        space = env.observation_space
        self.observation_space = gym.spaces.Box(
            space.low.astype(np.float32), space.high.astype(np.float32), dtype=np.float32
        )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return observation.astype(np.float32)


class _BoxGymWrapper(GymWrapper):
    """torchrl's GymWrapper with direct readers for an env of flat float32 ``Box`` spaces.

    GymLikeEnv's ``read_action``, ``read_obs`` and ``read_reward``, the hooks it has env
    wrappers override, look the specs up and run their general ``to_numpy`` / ``encode`` at
    every step: some 160 of the 640 Python calls of a HalfCheetah step, for what is here one
    conversion each. These give the same tensors (dtype, shape and values; checked over a
    rollout with resets), and the rest of the step (done flags, ``_step_proc_data``, the
    collector's ``step_and_maybe_reset``) stays torchrl's.
    """

    def read_action(self, action: torch.Tensor) -> np.ndarray:
        # Bounded.to_numpy(action, safe=False)
        return action.detach().cpu().numpy()

    def read_obs(self, observations: np.ndarray) -> dict[str, torch.Tensor]:
        # the observation spec's encode: a float32 tensor of the spec's shape, (17,) here
        return {"observation": torch.as_tensor(observations, dtype=torch.float32)}

    def read_reward(self, reward: float) -> torch.Tensor:
        # the reward spec's encode: float32, shape (1,)
        return torch.as_tensor(reward, dtype=torch.float32).reshape(1)


def make_env(
    num_envs: int = 1, seed: int = 0, device: str | torch.device = "cpu", *, episode_steps: int
) -> EnvBase:
    """``HalfCheetah-v5`` with float32 observations; actions are already in ``[-1, 1]^6``.

    A gymnasium wrapper casts the observation (numpy's float64 -> float32 rounding: the values
    torchrl's ``DoubleToFloat`` gives), so torchrl steps the env without a transform of its own:
    a TransformedEnv layer costs more per step than the simulation itself. torchrl's GymWrapper
    reads the action, observation and reward with direct conversions (:class:`_BoxGymWrapper`).

    Args:
        num_envs: must be 1 (the benchmark runs one env, as imitation's side does).
        seed: the env's seed.
        device: device of the env's tensors.
        episode_steps: the time limit (gymnasium's ``max_episode_steps``).
    """
    if num_envs != 1:
        raise ValueError(f"the HalfCheetah benchmark runs one env, got num_envs={num_envs}")
    env = _BoxGymWrapper(
        _Float32Observation(gym.make(ENV_ID, max_episode_steps=episode_steps)),
        device=device,
    )
    env.set_seed(seed)
    return env


def env_factory(episode_steps: int) -> Callable[[int, int, str | torch.device], EnvBase]:
    """``make_env(num_envs, seed, device)`` as the trainers take it."""

    def factory(num_envs: int, seed: int, device: str | torch.device = "cpu") -> EnvBase:
        return make_env(num_envs, seed, device, episode_steps=episode_steps)

    return factory


def expert_config(budget: Budget) -> DDPGConfig:
    """DDPG for HalfCheetah as in Fujimoto et al.'s (TD3 paper) re-tuned DDPG: Gaussian
    exploration 0.1, both learning rates 1e-3, tau 0.005, one update per environment step,
    batch 256 as in their later TD3 code; the layer sizes are ``budget.expert_hidden``."""
    rollout = 50
    return DDPGConfig(
        total_frames=budget.expert_steps,
        epoch_cycles=max(1, 5_000 // rollout),
        rollout_steps=rollout,
        train_steps=rollout,
        critic_lr=1e-3,
        actor_lr=1e-3,
        buffer_size=max(budget.expert_steps, 1),
        gamma=0.99,
        tau=0.005,
        batch_size=256,
        warmup_frames=budget.expert_warmup,
        noise="gaussian",
        noise_sigma=0.1,
        actor_hidden=list(budget.expert_hidden),
        critic_hidden=list(budget.expert_hidden),
    )


def train_expert(budget: Budget, out_dir: Path, *, progress: bool = False) -> TensorDictModule:
    """Trains (or resumes, or loads a finished) DDPG expert in ``out_dir``."""
    return train_ddpg(
        env_factory(budget.episode_steps),
        expert_config(budget),
        out_dir,
        seed=budget.seed,
        progress=progress,
    )


class HumanProxyPolicy:
    """A scripted, weaker stand-in for a person built on the expert (source ``human_proxy``).

    It looks at the state only every ``decision_every`` steps (a reaction delay of up to
    ``decision_every - 1`` steps, i.e. 0.05 s each in HalfCheetah) and holds the action it chose
    until the next look; it pushes with ``gain`` times the expert's action and adds Gaussian
    motor noise of standard deviation ``noise``, clipped to ``[-1, 1]``. A new episode (``is_init``
    from torchrl's InitTracker) makes it look at once.

    Args:
        expert: the expert actor (``"observation"`` -> ``"action"``).
        decision_every: steps per decision (>= 1).
        gain: scale of the expert's action (in ``(0, 1]``).
        noise: standard deviation of the added noise (>= 0).
        seed: seed of the noise.
    """

    def __init__(
        self,
        expert: TensorDictModule,
        *,
        decision_every: int = 4,
        gain: float = 0.7,
        noise: float = 0.3,
        seed: int = 0,
    ) -> None:
        if isinstance(decision_every, bool) or not isinstance(decision_every, int):
            raise ValueError(f"decision_every must be a positive int, got {decision_every!r}")
        if decision_every < 1:
            raise ValueError(f"decision_every must be a positive int, got {decision_every!r}")
        if not 0 < gain <= 1:
            raise ValueError(f"gain must lie in (0, 1], got {gain}")
        if not noise >= 0:
            raise ValueError(f"noise must be >= 0, got {noise}")
        self.expert = deterministic_policy(expert)
        self.decision_every = decision_every
        self.gain = gain
        self.noise = noise
        self._generator = torch.Generator().manual_seed(seed)
        self._held: torch.Tensor | None = None
        self._since = 0

    def describe(self) -> dict[str, Any]:
        """The proxy's settings, stored in the dataset's metadata."""
        return {
            "kind": "ddpg expert with late, held, weakened, noisy actions",
            "decision_every": self.decision_every,
            "gain": self.gain,
            "noise": self.noise,
        }

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        init = tensordict.get("is_init", None)
        if init is not None and bool(init.any()):
            self._held = None
        if self._held is None or self._since >= self.decision_every:
            action = self.expert(tensordict.copy()).get("action")
            noise = torch.randn(action.shape, generator=self._generator) * self.noise
            self._held = (self.gain * action + noise.to(action)).clamp(-1.0, 1.0)
            self._since = 0
        self._since += 1
        tensordict.set("action", self._held.clone())
        return tensordict


def _recording_env(budget: Budget, seed: int) -> EnvBase:
    return make_env(1, seed, episode_steps=budget.episode_steps).append_transform(InitTracker())


def record_rl_expert(
    actor: TensorDictModule, budget: Budget, path: Path, *, policy_id: str
) -> ExpertDataset:
    """Records ``budget.demo_episodes`` deterministic expert episodes (source ``rl_expert``)."""
    return record_episodes(
        _recording_env(budget, budget.seed + 1_000),
        deterministic_policy(actor),
        path,
        episodes=budget.demo_episodes,
        source="rl_expert",
        env_id=ENV_ID,
        policy_id=policy_id,
        metadata={"algorithm": "torchrl DDPG", "expert_steps": budget.expert_steps},
        frames_per_batch=min(1000, budget.episode_steps),
    )


def record_human_proxy(
    actor: TensorDictModule, budget: Budget, path: Path, *, policy_id: str
) -> ExpertDataset:
    """Records ``budget.demo_episodes`` episodes of :class:`HumanProxyPolicy` (``human_proxy``)."""
    proxy = HumanProxyPolicy(actor, seed=budget.seed + 2_000)
    return record_episodes(
        _recording_env(budget, budget.seed + 2_000),
        proxy,
        path,
        episodes=budget.demo_episodes,
        source="human_proxy",
        env_id=ENV_ID,
        policy_id=policy_id,
        metadata={"proxy": proxy.describe()},
        frames_per_batch=min(1000, budget.episode_steps),
    )


def gail_config(budget: Budget) -> GAILConfig:
    """The trainer's defaults (OpenAI Baselines' GAIL / ppo1 MuJoCo values) on this budget."""
    return GAILConfig(
        total_frames=budget.gail_frames,
        frames_per_batch=budget.frames_per_batch,
        g_step=budget.g_step,
        minibatch_size=min(64, budget.frames_per_batch),
        checkpoint_every=max(budget.gail_frames, 1),
    )


def run_gail(
    budget: Budget,
    alpha: float,
    out_dir: Path,
    *,
    rl_expert: ExpertDataset,
    human_proxy: ExpertDataset,
    timings: dict[str, float] | None = None,
) -> tuple[TensorDictModule, float]:
    """Trains hybrid-torchrl's GAIL at ``alpha``; returns the policy and the training seconds.

    Only the sources alpha weights are handed over: ``alpha = 1`` never sees human-proxy pairs,
    ``alpha = 0`` never sees RL-expert pairs. ``timings``, when given, receives the training
    loop's own figures (``train/fps`` and ``train/cpu_seconds``: the loop without building the
    env, networks and losses, as imitation's side times ``trainer.train`` alone).
    """
    started = time.perf_counter()
    policy = train_gail(
        env_factory(budget.episode_steps),
        gail_config(budget),
        out_dir,
        rl_expert=rl_expert if alpha > 0 else None,
        human=human_proxy if alpha < 1 else None,
        alpha=alpha,
        seed=budget.seed,
        progress=False,
        logger=None if timings is None else _Timings(timings),
    )
    return policy, time.perf_counter() - started


class _Timings(Logger):
    """Keeps the training loop's ``train/fps`` and ``train/cpu_seconds``; drops the rest."""

    KEPT = ("train/fps", "train/cpu_seconds")

    def __init__(self, values: dict[str, float]) -> None:
        self.values = values
        super().__init__(exp_name="timings", log_dir="")

    def _create_experiment(self) -> None:
        return None

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        if name in self.KEPT:
            self.values[name] = float(value)

    def log_video(self, name: str, video: Any, step: int | None = None, **kwargs: Any) -> None:
        return None

    def log_hparams(self, cfg: Any) -> None:
        return None

    def log_histogram(self, name: str, data: Any, **kwargs: Any) -> None:
        return None

    def __repr__(self) -> str:
        return f"_Timings({self.values})"


def evaluate(policy: Policy | None, budget: Budget, *, seed: int) -> list[float]:
    """Returns of ``budget.eval_episodes`` episodes of ``policy`` (``None``: uniform random
    actions), each on its own seed, without exploration."""
    returns = []
    for episode in range(budget.eval_episodes):
        # InitTracker: a stateful policy (the human proxy) sees where each episode starts.
        env = make_env(1, seed + episode, episode_steps=budget.episode_steps).append_transform(
            InitTracker()
        )
        torch.manual_seed(seed + episode)
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            rollout = env.rollout(budget.episode_steps, policy, break_when_any_done=True)
        returns.append(float(rollout.get(("next", "reward")).sum()))
        env.close()
    return returns


def normalised_return(value: float, random_value: float, expert_value: float) -> float:
    """``(R - R_random) / (R_expert - R_random)``: 0 is the random policy, 1 the expert.

    Raises:
        ValueError: when the expert does not beat the random policy (the scale is undefined).
    """
    if not expert_value > random_value:
        raise ValueError(
            f"the expert's return ({expert_value}) must exceed the random policy's "
            f"({random_value}) to normalise returns"
        )
    return (value - random_value) / (expert_value - random_value)


def export_transitions(dataset: ExpertDataset, path: Path) -> dict[str, Any]:
    """Writes a dataset's transitions as ``.npz`` (``obs``, ``acts``, ``next_obs``, ``dones``,
    ``rewards``, ``episode_starts``) for the imitation side; returns its summary."""
    td = dataset.td
    done = td.get(("next", "done")).reshape(-1).numpy().astype(bool)
    arrays = {
        "obs": td.get("observation").numpy().astype(np.float32),
        "acts": td.get("action").numpy().astype(np.float32),
        "next_obs": td.get(("next", "observation")).numpy().astype(np.float32),
        "dones": done,
        "rewards": td.get(("next", "reward")).reshape(-1).numpy().astype(np.float32),
        "episode_starts": np.asarray([start for start, _ in dataset.episodes], dtype=np.int64),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    summary = {
        "source": dataset.source,
        "env_id": dataset.env_id,
        "transitions": len(dataset),
        "episodes": dataset.num_episodes,
        "mean_return": statistics.fmean(dataset.episode_returns),
    }
    path.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    return summary


def replay_check(path: Path, steps: int, out: Path | None = None) -> dict[str, float]:
    """Replays the first recorded episode's actions in ``HalfCheetah-v5`` from its first state.

    The state is rebuilt from the first observation (``qpos[1:]``, ``qvel``; the x position is not
    observed and moves nothing but itself), so the replay drifts from the recording by the float32
    rounding of that observation, amplified by the chaotic gait. ``imitation_gail.py
    --replay-check`` replays the same actions from the same rebuilt state on ``HalfCheetah-v4``:
    comparing the two replays with :func:`compare_replays` isolates the versions' dynamics.

    Args:
        path: the ``.npz`` of :func:`export_transitions`.
        steps: steps to replay (at most the first episode's).
        out: where to save the replayed ``obs`` and ``rewards`` (``.npz``), if given.

    Returns:
        the steps replayed and the largest absolute differences from the recording.
    """
    return replay_actions(ENV_ID, path, steps, out)


def compare_replays(first: Path, second: Path, steps: int | None = None) -> dict[str, float]:
    """Largest differences between two replays saved by :func:`replay_check` (or imitation's),
    over their first ``steps`` steps (all when ``None``).

    Raises:
        ValueError: the replays have different lengths.
    """
    a, b = np.load(first), np.load(second)
    if a["obs"].shape != b["obs"].shape:
        raise ValueError(
            f"the replays differ in length: {first} has {a['obs'].shape[0]} steps, {second} "
            f"has {b['obs'].shape[0]}"
        )
    count = a["obs"].shape[0] if steps is None else min(steps, a["obs"].shape[0])
    return {
        "steps": int(count),
        "max_obs_difference": float(np.abs(a["obs"][:count] - b["obs"][:count]).max()),
        "max_reward_difference": float(np.abs(a["rewards"][:count] - b["rewards"][:count]).max()),
    }


def imitation_policy(path: Path) -> Policy:
    """The deterministic policy of a PPO trained by ``imitation_gail.py``, rebuilt in torch.

    The file holds stable-baselines3's MLP actor layers in order (``weight_i``, ``bias_i``, tanh
    between them, as SB3's default ``MlpPolicy``); SB3's ``predict`` clips the mean action to the
    action space, so this does too.
    """
    data = np.load(path)
    layers: list[nn.Module] = []
    count = sum(1 for key in data.files if key.startswith("weight_"))
    if count == 0:
        raise ValueError(f"{path} holds no weight_<i> arrays of an exported policy")
    for index in range(count):
        weight = torch.as_tensor(data[f"weight_{index}"], dtype=torch.float32)
        linear = nn.Linear(weight.shape[1], weight.shape[0])
        linear.weight.data.copy_(weight)
        linear.bias.data.copy_(torch.as_tensor(data[f"bias_{index}"], dtype=torch.float32))
        layers.append(linear)
        if index < count - 1:
            layers.append(nn.Tanh())
    net = nn.Sequential(*layers).eval()

    def policy(tensordict: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            action = net(tensordict.get("observation").float()).clamp(-1.0, 1.0)
        tensordict.set("action", action)
        return tensordict

    return policy


def budget_dict(budget: Budget) -> dict[str, Any]:
    """The budget as JSON, with the GAIL frames actually run."""
    return {**asdict(budget), "gail_frames": budget.gail_frames}
