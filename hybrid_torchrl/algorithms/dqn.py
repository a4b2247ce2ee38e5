"""DQN teacher trainer (Table I), built from torchrl parts, resumable from its checkpoint.

Reads top to bottom like CleanRL's ``dqn_atari.py``: config, env, network, loss, collector,
replay buffer, the update on each batch; :class:`~hybrid_torchrl.algorithms.loop.TrainingLoop`
runs the loop around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.collectors import BaseCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, MultiStepTransform, RewardSum
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, HardUpdate
from torchrl.objectives.utils import distance_loss
from torchrl.record.loggers import Logger

from hybrid_torchrl.algorithms.common import (
    EnvFactory,
    append_transforms,
    fused_adam,
    load_trained,
    td_tensors,
    trained_run,
    write_config,
)
from hybrid_torchrl.algorithms.loop import Stateful, TrainingLoop
from hybrid_torchrl.algorithms.selection import ValidationSchedule, greedy_return
from hybrid_torchrl.collectors import CollectorConfig
from hybrid_torchrl.modules import CNN_LAYOUTS, make_q_network
from hybrid_torchrl.trainers.hooks import ScoreHook

__all__ = [
    "LOSS_FUNCTIONS",
    "DQNConfig",
    "ReplayMemory",
    "TensorDQNLoss",
    "anneal_epsilon",
    "greedy_score",
    "load_dqn",
    "train_dqn",
]

LOSS_FUNCTIONS = ("l1", "l2", "smooth_l1")

TEACHER_FILE = "teacher.pt"


@dataclass
class DQNConfig:
    """DQN hyperparameters; the field names follow Table I of the paper."""

    total_frames: int = 8_000_000
    lr: float = 1e-6
    batch_size: int = 32
    update_every: int = 4
    """Agent steps (summed over envs) per gradient update: Table I's update frequency."""
    buffer_size: int = 200_000
    learning_starts: int = 400_000
    """Table I's "observed frames": random-policy steps before learning starts."""
    gamma: float = 0.9
    eps_start: float = 1.0
    eps_end: float = 0.1
    eps_frames: int = 4_000_000
    target_update_interval: int = 10_000
    """Gradient updates between hard target-network copies."""
    num_envs: int = 8
    frames_per_batch: int = 256
    hidden: list[int] = field(default_factory=lambda: [512])
    cnn: str = "nature"
    """Layout of the frame torso (:data:`~hybrid_torchrl.modules.CNN_LAYOUTS`)."""
    obs_key: str = "observation"
    """Which observation the teacher sees: the frames or a compact ``"state"``."""
    loss_function: str = "l2"
    """torchrl ``DQNLoss``'s TD-error loss: ``"l2"``, ``"smooth_l1"`` (DeepMind's clipped error)."""
    double_dqn: bool = False
    """Double DQN targets (van Hasselt et al., 2016): the online network picks the next action."""
    dueling: bool = False
    """A dueling network's value and advantage streams (Wang et al., 2016), torchrl's
    ``DuelingMlpDQNet``."""
    n_steps: int = 1
    """Steps of the TD target (torchrl's ``MultiStepTransform``): ``n_steps`` rewards, discounted,
    then ``gamma ** n_steps`` times the target network's value (1: Algorithm 1's one-step
    target)."""
    reward_clip: float = 0.0
    """Clip the rewards the learner sees to ``[-reward_clip, reward_clip]`` (0: off). DeepMind's
    Atari DQN, which Table I follows, clips to 1: Gopher's raw 20- and 100-point rewards make
    squared TD errors swing by orders of magnitude. Datasets and scores keep the real rewards."""
    reward_scale: float = 1.0
    """Multiply the rewards the learner sees by this (1: off), the other way to bring a game's
    rewards to the learner's scale: ``1 / 20`` makes Gopher's smallest reward (a filled hole,
    20 points) 1 and keeps the game's ratios (a bonked gopher, 100 points, is 5), where
    ``reward_clip`` makes both 1. Q-values are then the game's score in units of its smallest
    reward. Not with ``reward_clip``: set one of the two. Datasets and scores keep the real
    rewards."""
    max_grad_norm: float = 10.0
    """Clip the gradient's norm to this before each step (0: off). The paper states none;
    Stable-Baselines3's DQN clips at 10, which keeps early TD errors from wrecking the net."""
    checkpoint_every: int = 50_000
    """Frames between checkpoints."""
    eval_every: int = 0
    """Frames between greedy evaluations on validation games; the best network evaluated
    becomes the teacher (DQN's Q-values swing from one stretch of training to the next). 0: no
    evaluation, the teacher is the last network."""
    eval_episodes: int = 16
    """Whole games per greedy evaluation."""

    def __post_init__(self) -> None:
        positive = (
            "total_frames",
            "batch_size",
            "update_every",
            "buffer_size",
            "num_envs",
            "frames_per_batch",
            "eps_frames",
            "target_update_interval",
            "checkpoint_every",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"dqn.{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"dqn.gamma must lie in (0, 1], got {self.gamma}")
        if not 0 <= self.eps_end <= self.eps_start <= 1:
            raise ValueError(
                f"dqn needs 0 <= eps_end <= eps_start <= 1, got {self.eps_start}, {self.eps_end}"
            )
        if self.lr <= 0:
            raise ValueError(f"dqn.lr must be > 0, got {self.lr}")
        if self.loss_function not in LOSS_FUNCTIONS:
            raise ValueError(
                f"dqn.loss_function must be one of {LOSS_FUNCTIONS}, got {self.loss_function!r}"
            )
        if self.cnn not in CNN_LAYOUTS:
            raise ValueError(f"dqn.cnn must be one of {CNN_LAYOUTS}, got {self.cnn!r}")
        if self.reward_clip < 0:
            raise ValueError(f"dqn.reward_clip must be >= 0 (0: off), got {self.reward_clip}")
        if not math.isfinite(self.reward_scale) or self.reward_scale <= 0:
            raise ValueError(
                f"dqn.reward_scale must be a finite number > 0 (1: off), got {self.reward_scale}"
            )
        if self.reward_clip and self.reward_scale != 1:
            raise ValueError(
                f"dqn.reward_scale={self.reward_scale} and dqn.reward_clip={self.reward_clip} "
                "both set the scale of the learner's rewards: set one (dqn.reward_clip=0 to "
                "scale, dqn.reward_scale=1 to clip)"
            )
        if self.max_grad_norm < 0:
            raise ValueError(f"dqn.max_grad_norm must be >= 0 (0: off), got {self.max_grad_norm}")
        if self.eval_every < 0 or self.eval_episodes <= 0:
            raise ValueError(
                f"dqn needs eval_every >= 0 (0: off) and eval_episodes > 0, got "
                f"{self.eval_every}, {self.eval_episodes}"
            )
        if isinstance(self.n_steps, bool) or not isinstance(self.n_steps, int) or self.n_steps < 1:
            raise ValueError(f"dqn.n_steps must be an int >= 1, got {self.n_steps!r}")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(
                f"dqn.frames_per_batch ({self.frames_per_batch}) must be a multiple of "
                f"dqn.num_envs ({self.num_envs})"
            )


class ReplayMemory:
    """What the DQN learner samples: collected batches in, minibatches out.

    :meth:`extend` takes a collected batch ``[num_envs, T]`` (the same games batch after batch)
    and keeps the keys the loss reads; clips each step's reward to ``±config.reward_clip``
    (DeepMind's DQN clips every reward, before any n-step sum) or multiplies it by
    ``config.reward_scale``; with ``config.n_steps > 1``
    turns the steps into n-step transitions with torchrl's ``MultiStepTransform``, which holds
    the last ``n_steps`` steps of every game until the next batch completes them; and stores
    them in a torchrl replay buffer of ``config.buffer_size`` transitions. Scores and datasets
    never pass through here: they keep the real rewards.

    Args:
        config: the DQN config (buffer, reward clipping or scaling and n-step settings).
        keys: the keys the loss reads, ``("next", ...)`` ones included.
        device: where the buffer's storage lives.
    """

    def __init__(
        self, config: DQNConfig, keys: list[Any], device: str | torch.device = "cpu"
    ) -> None:
        self.keys = keys
        self.reward_clip = config.reward_clip
        self.reward_scale = config.reward_scale
        # Sized per draw (sample): a buffer built with a batch size warns at every other size.
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size, device=device)
        )
        self.batch_size = config.batch_size
        self.multi_step = (
            MultiStepTransform(config.n_steps, config.gamma) if config.n_steps > 1 else None
        )

    def __len__(self) -> int:
        return len(self.buffer)

    def extend(self, batch: TensorDictBase) -> None:
        if batch.ndim != 2:
            raise ValueError(
                f"ReplayMemory.extend takes a batch [num_envs, T], got batch_size {batch.shape}"
            )
        transitions = batch.select(*self.keys, strict=False).copy()
        if self.reward_clip:
            reward = transitions.get(("next", "reward"))
            transitions.set(("next", "reward"), reward.clamp(-self.reward_clip, self.reward_clip))
        if self.reward_scale != 1:
            reward = transitions.get(("next", "reward"))
            transitions.set(("next", "reward"), reward * self.reward_scale)
        if self.multi_step is not None:
            transitions = self.multi_step.inv(transitions)
            if transitions is None:  # the first batch is shorter than n_steps
                return
        self.buffer.extend(transitions.reshape(-1))

    def sample(self, batches: int = 1) -> TensorDictBase:
        """``batches`` minibatches in one draw: ``[batches, batch_size]`` (``[batch_size]`` for
        one). Every index is drawn uniformly with replacement, as ``batches`` separate draws
        would be; one draw spares the buffer's per-call cost on every update."""
        if batches == 1:
            return self.buffer.sample(batch_size=self.batch_size)
        draw = self.buffer.sample(batch_size=batches * self.batch_size)
        return draw.reshape(batches, self.batch_size)


class TensorDQNLoss:
    """torchrl's :class:`~torchrl.objectives.DQNLoss` computed on plain tensors: the same loss,
    parameters and target parameters, without its TensorDict plumbing.

    On a small MLP that plumbing (a copy of the batch, three parameter swaps, the value
    estimator's key look-ups, the priority write) costs more than the network itself: the loss
    reads the online network's action values straight from the Q network inside ``actor``, and
    the target's through :func:`torch.func.functional_call` with ``loss``'s target parameters
    (which :class:`~torchrl.objectives.HardUpdate` copies in place, so they stay current).

    The value is DQNLoss's: ``distance(Q(s, a), y)`` averaged over the batch, with
    ``y = r + gamma ** k * (1 - terminated) * Q_target(s', a')``, ``k`` the batch's
    ``steps_to_next_obs`` (n-step transitions) or 1, and ``a'`` the online network's greedy
    action (Double DQN) or the target's own (then ``Q_target(s', a')`` is its max).

    Args:
        loss: the DQNLoss whose parameters train (``delay_value=True``: it holds a target).
        actor: the :class:`~torchrl.modules.QValueActor` ``loss`` was built on, an action-value
            module (out key ``"action_value"``) followed by its ``QValueModule``.
        obs_key: the observation the actor reads.
        gamma: the discount (``loss``'s value estimator's).
        loss_function: ``"l1"``, ``"l2"`` or ``"smooth_l1"`` (``loss``'s).
        double_dqn: Double DQN targets (``loss``'s).
    """

    def __init__(
        self,
        loss: DQNLoss,
        actor: QValueActor,
        *,
        obs_key: str,
        gamma: float,
        loss_function: str,
        double_dqn: bool,
    ) -> None:
        values = [m for m in actor.module if list(m.out_keys) == ["action_value"]]
        if len(values) != 1:
            raise ValueError(
                "TensorDQNLoss needs a QValueActor with one 'action_value' module, got "
                f"{[list(m.out_keys) for m in actor.module]}"
            )
        self.net = values[0].module
        prefix = next(name for name, module in actor.named_modules() if module is self.net)
        target = loss.target_value_network_params.flatten_keys(".")
        self.target_params = {
            name[len(prefix) + 1 :]: tensor
            for name, tensor in target.items()
            if name.startswith(prefix + ".")
        }
        missing = {name for name, _ in self.net.named_parameters()} - set(self.target_params)
        if missing:
            raise ValueError(f"DQNLoss holds no target for {sorted(missing)}")
        self.obs_key = obs_key
        self.gamma = gamma
        self.loss_function = loss_function
        self.double_dqn = double_dqn

    def batch_tensors(self, batch: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """The tensors :meth:`__call__` reads from a replay batch, in its argument order
        (leading dims kept: index them to split a ``[batches, batch_size]`` draw)."""
        action = batch.get("action")
        if action.dtype.is_floating_point or action.dtype == torch.bool:
            raise ValueError(f"TensorDQNLoss takes action indices, got {action.dtype} actions")
        return td_tensors(batch, self.obs_key, self.gamma)

    def __call__(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        next_obs: torch.Tensor,
        reward: torch.Tensor,
        bootstrap: torch.Tensor,
    ) -> torch.Tensor:
        """The loss of one batch: ``bootstrap`` is ``gamma ** k * (1 - terminated)``."""
        chosen = self.net(obs).gather(-1, action.unsqueeze(-1)).squeeze(-1)
        with torch.no_grad():
            next_target = torch.func.functional_call(self.net, self.target_params, (next_obs,))
            source = self.net(next_obs) if self.double_dqn else next_target
            next_action = source.argmax(-1, keepdim=True)
            next_value = next_target.gather(-1, next_action).squeeze(-1)
            target = reward + bootstrap * next_value
        return distance_loss(chosen, target, self.loss_function).mean()


def train_dqn(
    make_env: EnvFactory,
    config: DQNConfig,
    out_dir: str | Path,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
    logger: Logger | None = None,
    progress: bool = True,
    collector: CollectorConfig | None = None,
    make_eval_env: EnvFactory | None = None,
) -> QValueActor:
    """Trains a DQN teacher and returns its Q-value actor as training left it.

    Resumes from ``out_dir/checkpoint.pt`` when present (network, target, optimiser, exploration,
    frame count and the evaluations so far; the replay buffer refills from the resumed policy).
    A checkpoint is written every ``config.checkpoint_every`` frames and at the end.

    With ``config.eval_every``, the greedy network plays ``config.eval_episodes`` validation
    games (seeds from ``seed + 10_000``, apart from the pipeline's recording and evaluation
    seeds) every ``eval_every`` frames and once at the end; the best-scoring one is the teacher,
    saved as ``out_dir/teacher.pt`` (without evaluations: the last network). Every evaluation is
    kept in ``out_dir/evaluations.json``.

    Logs, with the frame count as step: ``train/score/*`` (episodes of the training env),
    ``train/loss`` and ``train/epsilon`` per batch once learning started,
    ``train/greedy_score`` per evaluation and ``train/fps`` at the end.

    Args:
        make_env: ``make_env(num_envs, seed, device) -> EnvBase``, a batched env with a
            categorical action.
        config: the hyperparameters.
        out_dir: where the checkpoint, ``teacher.pt``, ``config.json`` and
            ``evaluations.json`` go.
        seed: seed of the env and of torch.
        device: device of the networks and of the env's tensors.
        logger: a torchrl logger.
        progress: show a progress bar.
        collector: the collection backend (single process by default; for ``multiprocess`` and
            ``ray`` ``make_env`` must be picklable and ``config.num_envs`` a multiple of the
            number of workers).
        make_eval_env: the env factory of the greedy evaluations, whole games (``make_env`` may
            end episodes early, at a lost life say); default ``make_env``.
    """
    loop = _DQNLoop(
        make_env,
        config,
        out_dir,
        seed=seed,
        device=device,
        logger=logger,
        progress=progress,
        collector=collector,
        make_eval_env=make_eval_env or make_env,
    )
    return loop.run()


class _DQNLoop(TrainingLoop):
    checkpoint_counters = ("updates",)

    def __init__(
        self,
        make_env: EnvFactory,
        config: DQNConfig,
        out_dir: str | Path,
        *,
        seed: int,
        device: str | torch.device,
        logger: Logger | None,
        progress: bool,
        collector: CollectorConfig | None,
        make_eval_env: EnvFactory,
    ) -> None:
        super().__init__(
            out_dir,
            total_frames=config.total_frames,
            checkpoint_every=config.checkpoint_every,
            description="dqn teacher",
            logger=logger,
            progress=progress,
            collector=collector,
        )
        self.make_env, self.make_eval_env = make_env, make_eval_env
        self.config, self.seed, self.device = config, seed, device

    def build(self) -> None:
        config, device = self.config, self.device
        torch.manual_seed(self.seed)

        # env and network
        env = self.open_env(
            self.make_env,
            num_envs=config.num_envs,
            seed=self.seed,
            device=device,
            wrap=_with_episode_reward,
        )
        self.actor = make_q_network(
            env,
            obs_key=config.obs_key,
            hidden=config.hidden,
            cnn=config.cnn,
            dueling=config.dueling,
        ).to(device)
        self.exploration = EGreedyModule(
            # Unbatched: the same module acts in worker processes that step fewer envs.
            env.action_spec_unbatched,
            eps_init=config.eps_start,
            eps_end=config.eps_end,
            annealing_num_steps=config.eps_frames,
        ).to(device)
        self.policy = TensorDictSequential(self.actor, self.exploration)

        # loss, target network, optimiser
        self.loss = DQNLoss(
            self.actor,
            loss_function=config.loss_function,
            delay_value=True,
            double_dqn=config.double_dqn,
        )
        self.loss.make_value_estimator(gamma=config.gamma)
        self.target_updater = HardUpdate(
            self.loss, value_network_update_interval=config.target_update_interval
        )
        # DQNLoss's loss on plain tensors: on a small network its TensorDict plumbing costs
        # more than the network (benchmarks/bench_dqn_teacher.py).
        self.tensor_loss = TensorDQNLoss(
            self.loss,
            self.actor,
            obs_key=config.obs_key,
            gamma=config.gamma,
            loss_function=config.loss_function,
            double_dqn=config.double_dqn,
        )
        self.parameters = list(self.loss.parameters())
        self.optimizer = fused_adam(self.parameters, lr=config.lr)
        self.updates = 0
        self.validation = ValidationSchedule(
            self.out_dir,
            self.actor,
            self.make_eval_env,
            every=config.eval_every,
            episodes=config.eval_episodes,
            seed=self.seed,
            device=device,
        )
        self.score_hook = ScoreHook()
        # Only what the loss reads: a teacher on the compact state keeps no frames in memory.
        self.transition_keys = [config.obs_key, ("next", config.obs_key), "action"]
        self.transition_keys += [
            ("next", key) for key in ("reward", "done", "terminated", "truncated")
        ]

    def checkpoint_components(self) -> dict[str, Stateful]:
        return {
            "loss": self.loss,
            "optimizer": self.optimizer,
            "exploration": self.exploration,
            "selection": self.validation.selection,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        # Checkpoints written before the greedy evaluations existed hold no selection.
        super().load_state_dict({"selection": None, **state})

    def make_collector(self, remaining_frames: int) -> BaseCollector:
        config = self.config
        backend = self.backend
        if config.n_steps > 1 and backend and backend.num_workers > 1 and not backend.sync:
            raise ValueError(
                f"dqn.n_steps={config.n_steps} needs every batch from the same games: use "
                f"collector.sync=true with {backend.num_workers} workers, or one worker"
            )
        collector = self.training_collector(
            self.policy,
            remaining_frames,
            frames_per_batch=config.frames_per_batch,
            # Until learning starts, the collector acts at random (Table I's observed frames).
            init_random_frames=max(0, config.learning_starts - self.frames_done),
        )
        self.memory = ReplayMemory(config, self.transition_keys, self.device)
        self.validation.start(self.frames_done)
        return collector

    def train_on(self, batch: TensorDictBase) -> dict[str, float]:
        config = self.config
        frames = batch.numel()
        self.memory.extend(batch)
        anneal_epsilon(self.exploration, frames)
        values = self.score_hook(batch)
        if self.frames_done >= config.learning_starts and len(self.memory):
            updates = max(1, frames // config.update_every)
            # Every update's minibatch in one draw (the buffer does not change between them).
            draw = self.memory.sample(updates).to(self.device)
            tensors = self.tensor_loss.batch_tensors(draw.reshape(updates, -1))
            for update in range(updates):
                loss_value = self.tensor_loss(*(tensor[update] for tensor in tensors))
                self.optimizer.zero_grad()
                loss_value.backward()
                if config.max_grad_norm:
                    torch.nn.utils.clip_grad_norm_(self.parameters, config.max_grad_norm)
                self.optimizer.step()
                self.target_updater.step()
                self.updates += 1
            values["train/loss"] = loss_value.item()
            values["train/epsilon"] = self.exploration.eps.item()
        return values

    def postfix(self, values: dict[str, float]) -> dict[str, str]:
        postfix = super().postfix(values)
        if postfix:
            postfix["eps"] = f"{self.exploration.eps.item():.2f}"
        return postfix

    def after_batch(self) -> dict[str, float]:
        return self.validation.after_batch(self.frames_done)

    def before_final_checkpoint(self) -> dict[str, float]:
        return self.validation.evaluate(self.frames_done)

    def finish(self) -> QValueActor:
        # A run killed between its last batch and its last evaluation evaluates here.
        self.log(self.validation.evaluate(self.frames_done))
        torch.save(self.validation.best_weights(), self.out_dir / TEACHER_FILE)
        write_config(self.out_dir, self.config)
        return self.actor


def anneal_epsilon(exploration: EGreedyModule, frames: int) -> None:
    """``exploration.step(frames)`` in one tensor op.

    torchrl's ``EGreedyModule.step`` lowers epsilon by ``(eps_init - eps_end) /
    annealing_num_steps`` once per frame, in a Python loop of ``frames`` tensor ops that goes on
    after epsilon reached ``eps_end``: tens of microseconds per frame, several percent of the
    compact-state teacher's. This lowers it by ``frames`` times that step at once, down to
    ``eps_end``: the same linear schedule, without the float32 rounding that the loop's
    thousands of subtractions add up (about 2e-5 after 1,024 frames of a 2,500-frame schedule).
    """
    decrement = (exploration.eps_init - exploration.eps_end) / exploration.annealing_num_steps
    exploration.eps.data.copy_(
        torch.maximum(exploration.eps_end, exploration.eps - decrement * frames)
    )


def _with_episode_reward(env: EnvBase) -> EnvBase:
    # torchrl's RewardSum lets ScoreHook score episodes longer than a collected batch (Gopher's
    # run to thousands of steps). Scores are per episode of the training env: with a lost life
    # made terminal, per life.
    return append_transforms(env, RewardSum())


def load_dqn(
    env: EnvBase,
    out_dir: str | Path,
    config: DQNConfig | None = None,
    device: str | torch.device = "cpu",
) -> QValueActor:
    """The trained teacher's Q-value actor from ``out_dir/teacher.pt``, in eval mode.

    Wrap it in :func:`~hybrid_torchrl.modules.deterministic_policy` for its greedy play.

    Args:
        env: an env with the training env's specs (only its specs are read).
        out_dir: the folder :func:`train_dqn` wrote.
        config: the training config; defaults to ``out_dir/config.json``.
        device: where the actor goes.

    Raises:
        FileNotFoundError: ``teacher.pt`` (or ``config.json``) is missing.
        ValueError: the env's specs do not fit the saved network.
    """
    weights, config = trained_run(out_dir, TEACHER_FILE, DQNConfig, config, trainer="train_dqn")
    actor = make_q_network(
        env, obs_key=config.obs_key, hidden=config.hidden, cnn=config.cnn, dueling=config.dueling
    )
    obs_shape = tuple(env.observation_spec[config.obs_key].shape[env.batch_dims :])
    n_actions = env.action_spec.space.n
    fits = f"an env with {config.obs_key!r} of shape {obs_shape} and {n_actions} actions"
    return load_trained(actor, weights, device, fits=fits)


def greedy_score(
    make_env: EnvFactory,
    actor: QValueActor,
    episodes: int,
    *,
    seed: int,
    device: str | torch.device = "cpu",
) -> float:
    """Mean score of ``actor``'s greedy play over the first ``episodes`` games that end, in
    ``min(episodes, 8)`` games at a time seeded from ``seed``
    (:func:`~hybrid_torchrl.algorithms.selection.greedy_return`)."""
    return greedy_return(make_env, actor, episodes, seed=seed, device=device)
