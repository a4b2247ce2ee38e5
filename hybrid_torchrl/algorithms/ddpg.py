"""DDPG teacher trainer for continuous actions (Table III), built from torchrl parts, resumable.

The paper's TORCS RL expert is OpenAI Baselines' DDPG. This trainer keeps that implementation's
loop shape: an *epoch* is ``epoch_cycles`` cycles, and a *cycle* collects ``rollout_steps`` steps
of every env with the exploring actor, then runs ``train_steps`` gradient updates on minibatches
from the replay buffer, each followed by a soft target update (torchrl's ``DDPGLoss``, computed on
plain tensors by :class:`TensorDDPGLoss`). It reads top to bottom: config,
env, networks, loss, collector, replay buffer, the update of each cycle;
:class:`~hybrid_torchrl.algorithms.loop.TrainingLoop` runs the loop around it.

The env comes from a factory ``make_env(num_envs, seed, device) -> EnvBase`` with a flat float
``"observation"`` and a continuous ``"action"`` bounded to ``[-1, 1]^d`` (rescale a wider range
with :class:`torchrl.envs.transforms.ActionScaling`). The trainer adds torchrl's
:class:`~torchrl.envs.transforms.RewardSum` (for ``train/score/*``) and
:class:`~torchrl.envs.transforms.InitTracker` (the Ornstein-Uhlenbeck noise restarts with each
episode) when the env lacks them.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import BaseCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, MultiStepTransform
from torchrl.modules import AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule
from torchrl.objectives import DDPGLoss, SoftUpdate
from torchrl.objectives.utils import distance_loss
from torchrl.record.loggers import Logger

from hybrid_torchrl.algorithms.common import (
    EnvFactory,
    check_continuous_env,
    fused_adam,
    load_trained,
    td_tensors,
    trained_run,
    with_training_transforms,
    write_config,
)
from hybrid_torchrl.algorithms.loop import Stateful, TrainingLoop
from hybrid_torchrl.algorithms.selection import ValidationSchedule
from hybrid_torchrl.collectors import CollectorConfig
from hybrid_torchrl.modules import make_ddpg_actor, make_ddpg_critic
from hybrid_torchrl.trainers.hooks import ScoreHook

__all__ = [
    "NOISE_KINDS",
    "DDPGConfig",
    "TensorDDPGLoss",
    "load_ddpg",
    "train_ddpg",
    "update_cycle",
]

NOISE_KINDS = ("ou", "gaussian")

ACTOR_FILE = "actor.pt"


@dataclass
class DDPGConfig:
    """DDPG hyperparameters; defaults are the paper's Table III where it gives a value.

    Two Table III entries need reading:

    * **"Target network update tau 10"** cannot be a soft-update weight (it must lie in
      ``(0, 1]``). We read it as Baselines' default ``tau = 0.01`` (``1e-2`` with the exponent
      lost), applied after every gradient update: :math:`\\theta' \\leftarrow \\tau\\theta +
      (1 - \\tau)\\theta'`, the update of the paper's Algorithm 1.
    * **"Epochs 100" next to "Total timesteps 1e7"**: in Baselines' ``ddpg.learn`` the total
      timesteps, when given, *define* the number of epochs
      (``total // (epoch_cycles * rollout_steps)``, 5,000 here for one env) and an explicit epoch
      count is refused. We follow that rule: set either ``total_frames`` (the default profile,
      ``1e7``) or ``epochs`` (``total_frames=None, epochs=100`` runs
      ``100 * 20 * 100 * num_envs`` frames), not both.

    Values Table III does not give follow Baselines' DDPG defaults: ``batch_size`` 64, 64x64
    hidden layers (without Baselines' layer norm), no warm-up. Baselines' default exploration is
    adaptive parameter noise, which torchrl does not have; ``noise="ou"`` with ``sigma = 0.2`` is
    Baselines' ``ou_0.2`` option (and the noise of the gym_torcs DDPG).
    """

    total_frames: int | None = 10_000_000
    """Table III's total timesteps T_play (frames summed over envs); rounded up to whole cycles."""
    epochs: int | None = None
    """Table III's epochs, used only when ``total_frames`` is ``None`` (see the class docstring)."""
    epoch_cycles: int = 20
    """Cycles per epoch; scores and losses are logged and a checkpoint is written per epoch."""
    rollout_steps: int = 100
    """Steps of every env per cycle (a cycle collects ``rollout_steps * num_envs`` frames)."""
    train_steps: int = 50
    """Gradient updates (each followed by a soft target update) per cycle."""
    critic_lr: float = 1e-4
    actor_lr: float = 1e-3
    buffer_size: int = 1_000_000
    """Table III's replay memory, in transitions."""
    gamma: float = 0.99
    tau: float = 0.01
    """Soft target-update weight of the online networks (Table III's "tau 10", see above)."""
    batch_size: int = 64
    num_envs: int = 1
    warmup_frames: int = 0
    """Frames collected with uniformly random actions before the actor acts and learning starts."""
    noise: str = "ou"
    """``"ou"`` (Ornstein-Uhlenbeck, reset at each episode start) or ``"gaussian"``."""
    noise_sigma: float = 0.2
    noise_theta: float = 0.15
    """OU mean-reversion rate (only for ``noise="ou"``)."""
    noise_dt: float = 0.01
    """Time step of the OU process per agent step (only for ``noise="ou"``): each step moves the
    noise by ``theta * (0 - x) * dt + sigma * sqrt(dt) * N(0, 1)``. Baselines' ``1e-2`` is a
    slow random walk that starts from 0 at each episode and forgets its past only over
    ``1 / (theta * dt)`` steps; ``dt = 1`` (the gym_torcs DDPG's) is noise of stationary size
    about ``sigma / sqrt(2 theta)`` that changes sign within a few steps."""
    noise_sigma_end: float | None = None
    """Anneal the noise scale linearly to ``noise_sigma_end`` over ``noise_annealing_frames``;
    ``None`` keeps it constant, as Baselines does."""
    noise_annealing_frames: int = 1_000_000
    actor_hidden: list[int] = field(default_factory=lambda: [64, 64])
    critic_hidden: list[int] = field(default_factory=lambda: [64, 64])
    max_grad_norm: float | None = None
    """Clip each network's gradient norm (Baselines' ``clip_norm``, default off)."""
    n_steps: int = 1
    """Steps of the critic's TD target (torchrl's ``MultiStepTransform``): ``n_steps`` rewards,
    discounted, then ``gamma ** n_steps`` times the target critic's value of the target actor's
    action (1: the one-step target of the paper's Algorithm 2 and of Baselines)."""
    eval_every: int = 0
    """Frames between greedy validation episodes (``mu(s)``, no noise); the best actor evaluated
    becomes the teacher (DDPG's actor can collapse late in training). 0: no evaluation, the
    teacher is the last actor."""
    eval_episodes: int = 1
    """Episodes per validation."""

    def __post_init__(self) -> None:
        positive = (
            "epoch_cycles",
            "rollout_steps",
            "train_steps",
            "buffer_size",
            "batch_size",
            "num_envs",
            "noise_annealing_frames",
        )
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"ddpg.{name} must be a positive int, got {value!r}")
        if (self.total_frames is None) == (self.epochs is None):
            raise ValueError(
                "ddpg needs exactly one of total_frames and epochs (as in Baselines, where the "
                f"total timesteps define the epochs); got total_frames={self.total_frames!r}, "
                f"epochs={self.epochs!r}"
            )
        for name in ("total_frames", "epochs"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not isinstance(value, int)):
                raise ValueError(f"ddpg.{name} must be an int or None, got {value!r}")
            if value is not None and value <= 0:
                raise ValueError(f"ddpg.{name} must be > 0, got {value}")
        if self.warmup_frames < 0:
            raise ValueError(f"ddpg.warmup_frames must be >= 0, got {self.warmup_frames}")
        if isinstance(self.n_steps, bool) or not isinstance(self.n_steps, int) or self.n_steps < 1:
            raise ValueError(f"ddpg.n_steps must be an int >= 1, got {self.n_steps!r}")
        if self.eval_every < 0 or self.eval_episodes <= 0:
            raise ValueError(
                f"ddpg needs eval_every >= 0 (0: off) and eval_episodes > 0, got "
                f"{self.eval_every}, {self.eval_episodes}"
            )
        for name in ("critic_lr", "actor_lr", "noise_sigma", "noise_theta", "noise_dt"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ddpg.{name} must be > 0, got {getattr(self, name)}")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"ddpg.gamma must lie in (0, 1], got {self.gamma}")
        if not 0 < self.tau <= 1:
            raise ValueError(
                f"ddpg.tau must lie in (0, 1] (a soft-update weight, e.g. 0.01), got {self.tau}"
            )
        if self.noise not in NOISE_KINDS:
            raise ValueError(f"ddpg.noise must be one of {NOISE_KINDS}, got {self.noise!r}")
        if self.noise_sigma_end is not None and not self.noise_sigma_end >= 0:
            raise ValueError(f"ddpg.noise_sigma_end must be >= 0, got {self.noise_sigma_end}")
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"ddpg.max_grad_norm must be > 0 or None, got {self.max_grad_norm}")
        for name in ("actor_hidden", "critic_hidden"):
            sizes = list(getattr(self, name))
            if not sizes or any(
                isinstance(s, bool) or not isinstance(s, int) or s <= 0 for s in sizes
            ):
                raise ValueError(
                    f"ddpg.{name} must be a non-empty list of positive ints, got {sizes}"
                )
            setattr(self, name, sizes)

    @property
    def frames_per_cycle(self) -> int:
        """Frames one cycle collects: ``rollout_steps * num_envs``."""
        return self.rollout_steps * self.num_envs

    @property
    def run_frames(self) -> int:
        """Frames of the whole run, a whole number of cycles."""
        if self.total_frames is not None:
            cycles = -(-self.total_frames // self.frames_per_cycle)
        else:
            cycles = self.epochs * self.epoch_cycles
        return cycles * self.frames_per_cycle


def _make_exploration(config: DDPGConfig, env: EnvBase, device: torch.device) -> nn.Module:
    # The schedule scales the noise: eps goes from 1 to sigma_end / sigma.
    eps_end = 1.0 if config.noise_sigma_end is None else config.noise_sigma_end / config.noise_sigma
    if config.noise == "ou":
        return OrnsteinUhlenbeckProcessModule(
            # Unbatched: the same module acts in worker processes that step fewer envs.
            spec=env.action_spec_unbatched,
            eps_init=1.0,
            eps_end=eps_end,
            annealing_num_steps=config.noise_annealing_frames,
            theta=config.noise_theta,
            sigma=config.noise_sigma,
            dt=config.noise_dt,
            device=device,
        )
    return AdditiveGaussianModule(
        spec=env.action_spec_unbatched,
        sigma_init=config.noise_sigma,
        sigma_end=config.noise_sigma if config.noise_sigma_end is None else config.noise_sigma_end,
        annealing_num_steps=config.noise_annealing_frames,
        safe=True,
        device=device,
    )


class TensorDDPGLoss:
    """torchrl's :class:`~torchrl.objectives.DDPGLoss` computed on plain tensors: the same two
    losses of the same parameters and target parameters, without its TensorDict plumbing.

    On the small MLPs of a DDPG teacher that plumbing (batch copies, four parameter swaps per
    call, the value estimator's key look-ups, the priority write) costs several times the
    networks themselves. This reads the actor's and the critic's networks straight from the
    modules ``loss`` was built on (whose parameters are ``loss``'s trained ones), and the target
    networks through :func:`torch.func.functional_call` with ``loss``'s target parameters, which
    :class:`~torchrl.objectives.SoftUpdate` updates in place, so they stay current.

    With ``mu`` the actor, ``Q`` the critic and primes their targets, for a batch ``[B]``::

        loss_actor = mean_B( -Q_detached(s, mu(s)) )
        loss_value = mean_B( distance(Q(s, a), y) ),
            y = r + gamma ** k * (1 - terminated) * Q'(s', mu'(s'))

    ``k`` is the batch's ``steps_to_next_obs`` (n-step transitions) or 1. ``Q_detached`` reads
    the critic's parameters detached, so ``loss_actor``'s gradient reaches the actor only and
    ``loss_value``'s the critic only, as with DDPGLoss: one backward of their sum trains both.

    Args:
        loss: the DDPGLoss whose parameters train (``delay_actor`` and ``delay_value``: it holds
            both targets).
        gamma: the discount (``loss``'s value estimator's).
        loss_function: ``"l1"``, ``"l2"`` or ``"smooth_l1"`` (``loss``'s).
        obs_key: the observation both networks read.
    """

    def __init__(
        self, loss: DDPGLoss, *, gamma: float, loss_function: str, obs_key: str = "observation"
    ) -> None:
        self.actor_net = loss.actor_network.module
        self.critic_net = loss.value_network.module
        self.target_actor_params = _module_params(loss.target_actor_network_params, "target actor")
        self.target_critic_params = _module_params(
            loss.target_value_network_params, "target critic"
        )
        # Detached views share the parameters' storage: they follow every optimiser step.
        self.detached_critic_params = {
            name: param.detach() for name, param in self.critic_net.named_parameters()
        }
        for net, params, name in (
            (self.actor_net, self.target_actor_params, "actor"),
            (self.critic_net, self.target_critic_params, "critic"),
        ):
            missing = {n for n, _ in net.named_parameters()} - set(params)
            if missing:
                raise ValueError(f"DDPGLoss holds no target {name} for {sorted(missing)}")
        self.gamma = gamma
        self.loss_function = loss_function
        self.obs_key = obs_key

    def batch_tensors(self, batch: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """The tensors :meth:`__call__` reads from a replay batch, in its argument order
        (leading dims kept: index them to split a ``[batches, batch_size]`` draw)."""
        return td_tensors(batch, self.obs_key, self.gamma)

    def __call__(
        self,
        obs: torch.Tensor,
        action: torch.Tensor,
        next_obs: torch.Tensor,
        reward: torch.Tensor,
        bootstrap: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(loss_actor, loss_value)`` of one batch: ``bootstrap`` is
        ``gamma ** k * (1 - terminated)``."""
        call = torch.func.functional_call
        q_of_mu = call(self.critic_net, self.detached_critic_params, (obs, self.actor_net(obs)))
        loss_actor = -q_of_mu.squeeze(-1).mean()
        with torch.no_grad():
            next_action = call(self.actor_net, self.target_actor_params, (next_obs,))
            next_value = call(self.critic_net, self.target_critic_params, (next_obs, next_action))
            target = reward + bootstrap * next_value.squeeze(-1)
        chosen = self.critic_net(obs, action).squeeze(-1)
        loss_value = distance_loss(chosen, target, self.loss_function).mean()
        return loss_actor, loss_value


def update_cycle(
    tensor_loss: TensorDDPGLoss,
    draw: TensorDictBase,
    optimizers: Sequence[torch.optim.Optimizer],
    target_updater: SoftUpdate,
    *,
    max_grad_norm: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """A cycle's updates on ``draw``, ``[steps, batch_size]`` transitions: for each of its
    minibatches both losses, one backward of their sum, every optimiser's step (its gradient norm
    clipped to ``max_grad_norm`` first, when set) and a soft target update. Returns the last
    minibatch's ``(loss_actor, loss_value)``."""
    tensors = tensor_loss.batch_tensors(draw)
    groups = [[p for group in opt.param_groups for p in group["params"]] for opt in optimizers]
    for step in range(draw.shape[0]):
        loss_actor, loss_value = tensor_loss(*(t[step] for t in tensors))
        for optimizer in optimizers:
            optimizer.zero_grad()
        # The actor loss reads the critic through detached parameters and the value loss reads
        # the target actor, so one backward gives each network its own gradient.
        (loss_actor + loss_value).backward()
        if max_grad_norm is not None:
            for params in groups:
                torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
        for optimizer in optimizers:
            optimizer.step()
        target_updater.step()
    return loss_actor, loss_value


def _module_params(params: TensorDictBase, name: str) -> dict[str, torch.Tensor]:
    """``params`` (a loss's parameters of a ``TensorDictModule``, keyed ``module.<path>``) by the
    inner network's own parameter names."""
    flat = params.flatten_keys(".")
    if not all(key.startswith("module.") for key in flat.keys()):
        raise ValueError(f"the {name}'s parameters are not those of a TensorDictModule")
    return {key[len("module.") :]: tensor for key, tensor in flat.items()}


def train_ddpg(
    make_env: EnvFactory,
    config: DDPGConfig,
    out_dir: str | Path,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
    logger: Logger | None = None,
    progress: bool = True,
    collector: CollectorConfig | None = None,
    on_batch: Callable[[TensorDictBase], None] | None = None,
    make_eval_env: EnvFactory | None = None,
) -> TensorDictModule:
    """Trains a DDPG agent and returns its deterministic actor (``"observation"`` -> ``"action"``).

    Resumes from ``out_dir/checkpoint.pt`` when present (actor, critic, both target networks,
    both optimisers, noise schedule, frame count): the run continues at the saved frame and
    collects only the frames still missing, so calling it again with a larger ``total_frames``
    extends a finished run. The replay buffer is not saved (up to 1e6 transitions); it refills
    from the resumed actor, whose updates start again once it holds ``batch_size`` transitions.
    A checkpoint is written after every epoch and at the end, atomically.

    With ``config.eval_every``, the actor drives ``config.eval_episodes`` greedy validation
    episodes (seeds from ``seed + 10_000``, apart from the pipeline's recording and evaluation
    seeds) every ``eval_every`` frames and once at the end; the best-scoring actor is the teacher,
    saved as ``out_dir/actor.pt`` (without evaluations: the last actor). Every evaluation is kept
    in ``out_dir/evaluations.json`` and logged as ``train/greedy_score``; they resume with the
    checkpoint.

    Logs, with the frame count as step: ``train/score/*`` (returns of the episodes that ended in
    a cycle, from the env's reward), ``train/loss_actor``, ``train/loss_value``,
    ``train/noise_scale`` per epoch and ``train/fps`` at the end.

    Args:
        make_env: ``make_env(num_envs, seed, device) -> EnvBase`` with a flat float
            ``"observation"`` and an ``"action"`` in ``[-1, 1]^d``.
        config: the hyperparameters.
        out_dir: where ``checkpoint.pt``, the final ``actor.pt`` and ``config.json`` go.
        seed: seed of torch and of the env (a resumed run reseeds with ``seed + frames``, so it
            does not replay the first run's noise).
        device: device of the networks, the env's tensors and the replay buffer.
        logger: a torchrl logger.
        progress: show a progress bar.
        collector: the collection backend (single process by default; for ``multiprocess`` and
            ``ray`` ``make_env`` must be picklable and ``config.num_envs`` a multiple of the
            number of workers, each stepping its share for ``rollout_steps`` steps per cycle).
        on_batch: called with every collected batch (shape ``[num_envs, rollout_steps]``, with
            a leading worker dimension for ``multiprocess``) after it entered the replay buffer
            and before the cycle's updates.
        make_eval_env: the env factory of the validation episodes, whole episodes (default
            ``make_env``); one env at a time.

    Raises:
        ValueError: for an env whose specs do not fit (see
            :func:`~hybrid_torchrl.algorithms.common.check_continuous_env`).
    """
    loop = _DDPGLoop(
        make_env,
        config,
        out_dir,
        seed=seed,
        device=torch.device(device),
        logger=logger,
        progress=progress,
        collector=collector,
        on_batch=on_batch,
        make_eval_env=make_eval_env or make_env,
    )
    return loop.run()


class _DDPGLoop(TrainingLoop):
    checkpoint_counters = ("updates",)

    def __init__(
        self,
        make_env: EnvFactory,
        config: DDPGConfig,
        out_dir: str | Path,
        *,
        seed: int,
        device: torch.device,
        logger: Logger | None,
        progress: bool,
        collector: CollectorConfig | None,
        on_batch: Callable[[TensorDictBase], None] | None,
        make_eval_env: EnvFactory,
    ) -> None:
        super().__init__(
            out_dir,
            total_frames=config.run_frames,
            description="ddpg",
            logger=logger,
            progress=progress,
            collector=collector,
        )
        self.make_env, self.config, self.seed, self.device = make_env, config, seed, device
        self.on_batch, self.make_eval_env = on_batch, make_eval_env

    def build(self) -> None:
        config, device = self.config, self.device
        torch.manual_seed(self.seed + self.frames_done)

        # env and networks
        env = self.open_env(
            self.make_env,
            num_envs=config.num_envs,
            seed=self.seed + self.frames_done,
            device=device,
            wrap=partial(with_training_transforms, init_tracker=config.noise == "ou"),
        )
        obs_dim, action_dim = check_continuous_env(env)
        self.actor = make_ddpg_actor(obs_dim, action_dim, config.actor_hidden).to(device)
        critic = make_ddpg_critic(obs_dim, action_dim, config.critic_hidden).to(device)
        self.exploration = _make_exploration(config, env, device)
        self.policy = TensorDictSequential(self.actor, self.exploration)

        # loss, target networks, optimisers
        self.loss = DDPGLoss(
            self.actor, critic, loss_function="l2", delay_actor=True, delay_value=True
        )
        self.loss.make_value_estimator(gamma=config.gamma)
        # Before the tensor loss reads the target parameters: torchrl warns when they are read
        # from a loss that has no updater yet.
        self.target_updater = SoftUpdate(self.loss, tau=config.tau)
        # The same losses of the same parameters, on plain tensors (see TensorDDPGLoss).
        self.tensor_loss = TensorDDPGLoss(self.loss, gamma=config.gamma, loss_function="l2")
        self.actor_optimizer = fused_adam(
            self.loss.actor_network_params.values(True, True), lr=config.actor_lr
        )
        self.critic_optimizer = fused_adam(
            self.loss.value_network_params.values(True, True), lr=config.critic_lr
        )
        self.score_hook = ScoreHook()
        self.updates = 0
        self.cycle_losses: list[tuple[float, float]] = []
        self.validation = ValidationSchedule(
            self.out_dir,
            self.actor,
            self.make_eval_env,
            every=config.eval_every,
            episodes=config.eval_episodes,
            # The seed, not seed + frames: validation episodes are the same after a resume.
            seed=self.seed,
            device=device,
            max_envs=1,
        )

    def checkpoint_components(self) -> dict[str, Stateful]:
        return {
            "loss": self.loss,
            "actor_optimizer": self.actor_optimizer,
            "critic_optimizer": self.critic_optimizer,
            "exploration": self.exploration,
            "selection": self.validation.selection,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        # Checkpoints written before the validation episodes existed hold no selection.
        super().load_state_dict({"selection": None, **state})

    def make_collector(self, remaining_frames: int) -> BaseCollector:
        config = self.config
        backend = self.backend
        if config.n_steps > 1 and backend and backend.num_workers > 1 and not backend.sync:
            raise ValueError(
                f"ddpg.n_steps={config.n_steps} needs every batch from the same envs: use "
                f"collector.sync=true with {backend.num_workers} workers, or one worker"
            )
        collector = self.training_collector(
            self.policy,
            remaining_frames,
            frames_per_batch=config.frames_per_cycle,
            init_random_frames=max(0, config.warmup_frames - self.frames_done),
        )
        # Sized per draw: a buffer built with a batch size warns at every other size.
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.buffer_size, device=self.device)
        )
        # Holds the last n_steps steps of every env until the next batch completes them.
        self.multi_step = (
            MultiStepTransform(config.n_steps, config.gamma) if config.n_steps > 1 else None
        )
        self.validation.start(self.frames_done)
        return collector

    def train_on(self, batch: TensorDictBase) -> dict[str, float]:
        config = self.config
        self._store(batch)
        self.exploration.step(batch.numel())
        if self.on_batch is not None:
            self.on_batch(batch)
        values = self.score_hook(batch)

        if self.frames_done > config.warmup_frames and len(self.buffer) >= config.batch_size:
            # The cycle's minibatches in one draw, each drawn uniformly with replacement as
            # train_steps separate draws would be (the buffer does not change between them).
            steps, size = config.train_steps, config.batch_size
            draw = self.buffer.sample(batch_size=steps * size).to(self.device)
            loss_actor, loss_value = update_cycle(
                self.tensor_loss,
                draw.reshape(steps, size),
                (self.actor_optimizer, self.critic_optimizer),
                self.target_updater,
                max_grad_norm=config.max_grad_norm,
            )
            self.updates += steps
            self.cycle_losses.append((loss_actor.item(), loss_value.item()))

        if self._epoch_ends():
            if self.cycle_losses:
                actor_loss, value_loss = (
                    sum(v) / len(v) for v in zip(*self.cycle_losses, strict=True)
                )
                values["train/loss_actor"] = actor_loss
                values["train/loss_value"] = value_loss
                self.cycle_losses = []
            values["train/noise_scale"] = _noise_scale(self.exploration)
        return values

    def _store(self, batch: TensorDictBase) -> None:
        """Puts a collected batch into the replay buffer, as n-step transitions when asked."""
        if self.multi_step is None:
            self.buffer.extend(batch.reshape(-1))
            return
        # [envs, T] with time last, the same envs in the same rows batch after batch.
        steps = batch.reshape(-1, batch.shape[-1]) if batch.ndim != 1 else batch.unsqueeze(0)
        transitions = self.multi_step.inv(steps.copy())
        if transitions is not None:  # None while fewer than n_steps steps were collected
            self.buffer.extend(transitions.reshape(-1))

    def checkpoint_due(self, last_checkpoint: int) -> bool:
        # Baselines' epochs: a checkpoint closes each one.
        return self._epoch_ends()

    def after_batch(self) -> dict[str, float]:
        return self.validation.after_batch(self.frames_done)

    def before_final_checkpoint(self) -> dict[str, float]:
        return self.validation.evaluate(self.frames_done)

    def finish(self) -> TensorDictModule:
        # A run killed between its last batch and its last evaluation evaluates here.
        self.log(self.validation.evaluate(self.frames_done))
        torch.save(self.validation.best_weights(), self.out_dir / ACTOR_FILE)
        write_config(self.out_dir, self.config)
        return self.actor.eval()

    def _epoch_ends(self) -> bool:
        cycle = self.frames_done // self.config.frames_per_cycle
        return cycle % self.config.epoch_cycles == 0


def load_ddpg(
    env: EnvBase,
    out_dir: str | Path,
    config: DDPGConfig | None = None,
    device: str | torch.device = "cpu",
) -> TensorDictModule:
    """The trained deterministic actor from ``out_dir/actor.pt``, in eval mode.

    Args:
        env: an env with the training env's specs (only its specs are read).
        out_dir: the folder :func:`train_ddpg` wrote.
        config: the training config; defaults to ``out_dir/config.json``.
        device: where the actor goes.

    Raises:
        FileNotFoundError: ``actor.pt`` (or ``config.json``) is missing.
        ValueError: the env's specs do not fit the saved actor.
    """
    weights, config = trained_run(out_dir, ACTOR_FILE, DDPGConfig, config, trainer="train_ddpg")
    obs_dim, action_dim = check_continuous_env(env)
    actor = make_ddpg_actor(obs_dim, action_dim, config.actor_hidden)
    fits = f"an env with observation size {obs_dim} and action size {action_dim}"
    return load_trained(actor, weights, device, fits=fits)


def _noise_scale(exploration: nn.Module) -> float:
    value = getattr(exploration, "eps", None)
    if value is None:
        value = exploration.sigma
    return float(value)
