r"""GAIL and the paper's continuous hybrid (Fig. 4): a MixedGAILLoss discriminator and a TRPO or
PPO policy step.

Each collected batch of the student policy is scored by the discriminator
(:class:`~hybrid_torchrl.objectives.DiscriminatorReward`, applied to every batch): the
reward the policy sees is :math:`-\log(1 - D(s, a)) = \mathrm{softplus}(f_w(s, a))` at
``("next", "reward")``, while the env's own reward stays at ``("next", "env_reward")`` and its
episode sums (torchrl's :class:`~torchrl.envs.transforms.RewardSum`, inside the env, so before the
discriminator overwrites anything) give ``train/score/*``. torchrl's
:class:`~torchrl.objectives.value.GAE` and the policy step then update a
:class:`~torchrl.modules.ProbabilisticActor` (a tanh-squashed or, as Baselines', a plain Gaussian:
``config.policy_distribution``) on that batch, and every
``g_step`` batches the discriminator takes ``d_step`` Adam steps of
:class:`~hybrid_torchrl.objectives.MixedGAILLoss` on (policy pairs of the latest batch, rl_expert
pairs, human pairs sampled from the datasets' replay buffers): ``alpha = 0`` is plain GAIL on human
data, ``alpha = 0.5`` the paper's TORCS hybrid, ``alpha = 1`` GAIL on the RL expert.

The policy step is ``config.policy_update``: ``"trpo"``, the paper's (Algorithm 3, step 6: "take a
policy step ... using the TRPO rule"; the authors ran OpenAI Baselines' TRPO-GAIL), through
:class:`~hybrid_torchrl.objectives.TRPOLoss` (one natural-gradient step per batch, then
``vf_iters`` Adam epochs of the value function), or ``"ppo"``, torchrl's
:class:`~torchrl.objectives.ClipPPOLoss` (``ppo_epochs`` Adam epochs of minibatches). The expert
datasets must hold
``"observation"`` and ``"action"`` in the trainer's env's spaces (actions in ``[-1, 1]^d``):
record them through the same env factory, e.g. with
:func:`~hybrid_torchrl.data.record_episodes`.

The update of each batch is written here; :class:`~hybrid_torchrl.algorithms.loop.TrainingLoop`
runs the loop around it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, dispatch
from torchrl.collectors import BaseCollector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import GAE
from torchrl.record.loggers import Logger

from hybrid_torchrl.algorithms.common import (
    EnvFactory,
    check_continuous_env,
    fused_adam,
    load_trained,
    trained_run,
    with_training_transforms,
    write_config,
)
from hybrid_torchrl.algorithms.loop import Stateful, TrainingLoop
from hybrid_torchrl.collectors import CollectorConfig, EpisodeRewardSum
from hybrid_torchrl.data import DatasetView, ExpertDataset
from hybrid_torchrl.modules import (
    GaussianSampler,
    ObservationNormalizer,
    make_discriminator,
    make_gail_policy,
    make_gail_value,
)
from hybrid_torchrl.modules.builders import POLICY_DISTRIBUTIONS, WEIGHT_INITS
from hybrid_torchrl.modules.networks import DISCRIMINATOR_ACTIVATIONS
from hybrid_torchrl.modules.sampler import (
    PREIMAGE_KEY,
    calls_directly,
    check_gaussian_actor,
    gaussian_draw_log_prob,
    gaussian_log_prob,
    gaussian_params,
)
from hybrid_torchrl.objectives import DiscriminatorReward, MixedGAILLoss, TRPOLoss
from hybrid_torchrl.objectives.common import check_alpha
from hybrid_torchrl.trainers.hooks import DiscriminatorAccuracyHook, ScoreHook

__all__ = ["ExpertData", "GAILConfig", "load_gail", "train_gail"]

_OBS_KEY = "observation"
_ACTION_KEY = "action"
_PAIR_KEYS = (_OBS_KEY, _ACTION_KEY)
_ENV_REWARD_KEY = ("next", "env_reward")
_EPISODE_REWARD_KEY = ("next", "episode_reward")
# ClipPPOLoss outputs that are not losses but tell whether the policy steps stay small.
_PPO_DIAGNOSTICS = ("kl_approx", "clip_fraction", "entropy")
# TRPOLoss.policy_step's diagnostics that the trainer logs.
_TRPO_DIAGNOSTICS = (
    "kl",
    "surrogate_improvement",
    "expected_improvement",
    "step_fraction",
    "line_search_steps",
    "accepted",
    "grad_norm",
)
POLICY_UPDATES = ("trpo", "ppo")
POLICY_FILE = "policy.pt"
RUN_FILE = "imitation.json"
_HUMAN_SOURCES = ("human", "human_proxy")

ExpertData = ExpertDataset | DatasetView


@dataclass
class GAILConfig:
    """GAIL / hybrid hyperparameters.

    The paper's Table IV ("Hyperparameters used for GAIL and Hybrid model training on Torcs")
    has no content in our copy of the paper, so **the defaults are OpenAI Baselines' GAIL
    defaults, not values read from Table IV**: ``g_step`` 3, ``d_step`` 1, policy entropy
    coefficient 0, discriminator entropy coefficient 1e-3, adversary hidden size 100 (two
    layers, tanh), policy hidden 100x100 (tanh), Baselines' initial weights, ``gamma`` 0.995, GAE ``lambda`` 0.97,
    ``frames_per_batch`` 1024 (``timesteps_per_batch``), discriminator Adam step 3e-4
    (``d_stepsize``), 5e6 timesteps. Baselines' policy step is TRPO, as the paper's Algorithm 3
    says; its values (the ``trpo_mpi.learn`` call of ``baselines/gail/run_mujoco.py``) are the
    TRPO fields' defaults. ``policy_update`` still defaults to ``"ppo"``, whose values (10
    epochs, minibatch 64, Adam 3e-4, clip 0.2, value coefficient 1, standardised advantages) are
    Baselines' ``ppo1`` MuJoCo defaults; the TORCS ``paper`` profile sets ``"trpo"``.
    """

    total_frames: int = 5_000_000
    frames_per_batch: int = 1024
    """Frames per collected batch (over all envs): one policy step (TRPO's step, or PPO's
    epochs) on it."""
    num_envs: int = 1
    g_step: int = 3
    """Policy steps (collected batches) per discriminator step."""
    d_step: int = 1
    """Discriminator minibatches per discriminator step; the latest batch is split into
    ``d_step`` parts, each matched with as many pairs from each expert source (Baselines)."""
    d_lr: float = 3e-4
    d_entropy_coef: float = 1e-3
    adversary_hidden: int = 100
    policy_hidden: list[int] = field(default_factory=lambda: [100, 100])
    gamma: float = 0.995
    gae_lambda: float = 0.97
    policy_entropy_coef: float = 0.0
    ppo_epochs: int = 10
    minibatch_size: int = 64
    policy_lr: float = 3e-4
    clip_epsilon: float = 0.2
    critic_coef: float = 1.0
    normalize_advantage: bool = True
    max_grad_norm: float | None = None
    """Clip the policy's and value's gradient norm (off in Baselines)."""
    init_log_std: float = 0.0
    """Initial log standard deviation of the (pre-tanh) Gaussian; Baselines starts at 0."""
    normalize_observations: bool = True
    """Standardise the observations by running statistics in front of the policy and value
    (clipped to +-5) and of the discriminator, as Baselines' GAIL does (``ob_rms`` of
    ``gail/mlp_policy.py``, ``obs_rms`` of ``gail/adversary.py``). The policy's statistics take
    in each batch before its policy step, the discriminator's each minibatch of policy and
    expert-mixture pairs before its step (``gail/trpo_mpi.py``)."""
    adversary_activation: str = "tanh"
    """The discriminator's hidden activation, ``"tanh"`` (Baselines' ``TransitionClassifier``:
    the logit stays bounded far from the data) or ``"relu"``."""
    weight_init: str = "baselines"
    """How the policy, value and discriminator start: ``"baselines"`` (Baselines' GAIL: normc
    rows, the action mean's layer at 0.01, a Glorot-uniform discriminator) or ``"pytorch"``
    (``nn.Linear``'s own); see :data:`~hybrid_torchrl.modules.builders.WEIGHT_INITS`."""
    policy_distribution: str = "tanh_normal"
    """The policy's action distribution: ``"tanh_normal"`` (a tanh-squashed Gaussian, every draw
    inside the action's bounds) or ``"normal"`` (Baselines' ``DiagGaussianPdType`` on the raw
    action: the env clips the draws, the discriminator sees them raw, and the deterministic
    action is the mean clipped to the bounds); see
    :data:`~hybrid_torchrl.modules.builders.POLICY_DISTRIBUTIONS`. The default is not
    Baselines': students trained before the choice existed are tanh-Gaussians, and their saved
    configs, which lack the field, load with it."""
    policy_update: str = "ppo"
    """The policy step: ``"trpo"`` (the paper's Algorithm 3, step 6; Baselines' TRPO-GAIL) or
    ``"ppo"`` (torchrl's ClipPPOLoss with the PPO fields above)."""
    max_kl: float = 0.01
    """TRPO: the trust region's radius in mean KL; ``max_kl=0.01`` in Baselines'
    ``gail/run_mujoco.py`` (its ``--max_kl`` default too)."""
    cg_iters: int = 10
    """TRPO: conjugate-gradient iterations; ``cg_iters=10`` in ``gail/run_mujoco.py``."""
    cg_damping: float = 0.1
    """TRPO: damping added to the Fisher matrix; ``cg_damping=0.1`` in ``gail/run_mujoco.py``
    (``trpo_mpi.learn``'s own default is 1e-2)."""
    line_search_steps: int = 10
    """TRPO: backtracking steps (each halves the step); 10 in ``gail/trpo_mpi.py``."""
    kl_tolerance: float = 1.5
    """TRPO: a line-search step is kept when its mean KL is at most ``kl_tolerance * max_kl``;
    ``gail/trpo_mpi.py`` rejects ``kl > max_kl * 1.5``. 1 keeps the trust region exact."""
    fisher_subsample: int = 5
    """TRPO: the Fisher-vector products use every n-th sample of the batch; ``gail/trpo_mpi.py``
    uses ``arr[::5]``."""
    vf_iters: int = 5
    """TRPO: epochs of the value function's Adam steps per batch; ``vf_iters=5`` in
    ``gail/run_mujoco.py``."""
    vf_lr: float = 1e-3
    """TRPO: the value function's Adam step size; ``vf_stepsize=1e-3`` in ``gail/run_mujoco.py``
    (``trpo_mpi.learn``'s own default is 3e-4)."""
    vf_minibatch_size: int = 128
    """TRPO: the value function's minibatch; ``gail/trpo_mpi.py`` uses 128 and drops the last,
    partial one."""
    checkpoint_every: int = 50_000
    """Frames between checkpoints (one is also written at the end)."""

    @property
    def discriminator_steps(self) -> int:
        """The discriminator's Adam steps over the whole run: ``d_step`` after every ``g_step``
        batches. Baselines' full run (5e6 frames, batches of 1024, 3 and 1) makes about 1,630.
        Far fewer leave ``D`` near 0.5 everywhere, and the reward ``-log(1 - D)`` near log 2 at
        every step: a bonus for staying alive that says nothing about driving like the expert.
        """
        return self.total_frames // self.frames_per_batch // self.g_step * self.d_step

    def __post_init__(self) -> None:
        positive = (
            "total_frames",
            "frames_per_batch",
            "num_envs",
            "g_step",
            "d_step",
            "adversary_hidden",
            "ppo_epochs",
            "minibatch_size",
            "checkpoint_every",
            "cg_iters",
            "line_search_steps",
            "fisher_subsample",
            "vf_iters",
            "vf_minibatch_size",
        )
        for name in positive:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"gail.{name} must be a positive int, got {value!r}")
        if not isinstance(self.normalize_observations, bool):
            raise ValueError(
                "gail.normalize_observations must be true or false, got "
                f"{self.normalize_observations!r}"
            )
        if self.adversary_activation not in DISCRIMINATOR_ACTIVATIONS:
            raise ValueError(
                f"gail.adversary_activation must be one of {sorted(DISCRIMINATOR_ACTIVATIONS)}, "
                f"got {self.adversary_activation!r}"
            )
        if self.weight_init not in WEIGHT_INITS:
            raise ValueError(
                f"gail.weight_init must be one of {WEIGHT_INITS}, got {self.weight_init!r}"
            )
        if self.policy_distribution not in POLICY_DISTRIBUTIONS:
            raise ValueError(
                f"gail.policy_distribution must be one of {POLICY_DISTRIBUTIONS}, got "
                f"{self.policy_distribution!r}"
            )
        if self.policy_update not in POLICY_UPDATES:
            raise ValueError(
                f"gail.policy_update must be one of {POLICY_UPDATES}, got {self.policy_update!r}"
            )
        for name in ("d_lr", "policy_lr", "clip_epsilon", "max_kl", "kl_tolerance", "vf_lr"):
            if not getattr(self, name) > 0:
                raise ValueError(f"gail.{name} must be > 0, got {getattr(self, name)}")
        for name in ("d_entropy_coef", "policy_entropy_coef", "critic_coef", "cg_damping"):
            if getattr(self, name) < 0:
                raise ValueError(f"gail.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("gamma", "gae_lambda"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"gail.{name} must lie in (0, 1], got {getattr(self, name)}")
        if self.frames_per_batch % self.num_envs:
            raise ValueError(
                f"gail.frames_per_batch ({self.frames_per_batch}) must be a multiple of "
                f"gail.num_envs ({self.num_envs})"
            )
        if self.minibatch_size > self.frames_per_batch:
            raise ValueError(
                f"gail.minibatch_size ({self.minibatch_size}) must be <= gail.frames_per_batch "
                f"({self.frames_per_batch})"
            )
        if self.d_step > self.frames_per_batch:
            raise ValueError(
                f"gail.d_step ({self.d_step}) must be <= gail.frames_per_batch "
                f"({self.frames_per_batch}): each discriminator minibatch needs a policy pair"
            )
        if self.policy_update == "trpo":
            if self.vf_minibatch_size > self.frames_per_batch:
                raise ValueError(
                    f"gail.vf_minibatch_size ({self.vf_minibatch_size}) must be <= "
                    f"gail.frames_per_batch ({self.frames_per_batch})"
                )
            if self.policy_entropy_coef > 0 and self.policy_distribution == "tanh_normal":
                raise ValueError(
                    f"gail.policy_entropy_coef must be 0 with policy_update 'trpo' and "
                    f"policy_distribution 'tanh_normal', got {self.policy_entropy_coef}: the "
                    "tanh-Gaussian policy has no analytic entropy for TRPO's surrogate "
                    "(Baselines' GAIL uses 0)"
                )
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"gail.max_grad_norm must be > 0 or None, got {self.max_grad_norm}")
        sizes = list(self.policy_hidden)
        if not sizes or any(isinstance(s, bool) or not isinstance(s, int) or s <= 0 for s in sizes):
            raise ValueError(
                f"gail.policy_hidden must be a non-empty list of positive ints, got {sizes}"
            )
        self.policy_hidden = sizes


def _check_expert(
    data: ExpertData | None,
    slot: str,
    sources: tuple[str, ...],
    obs_dim: int,
    action_dim: int,
) -> None:
    if data is None:
        return
    if not isinstance(data, ExpertDataset | DatasetView):
        raise ValueError(
            f"{slot} must be an ExpertDataset (or a split of one) or None, got "
            f"{type(data).__name__}"
        )
    if data.source not in sources:
        raise ValueError(
            f"the {slot} data must have source {' or '.join(map(repr, sources))}, got "
            f"{data.source!r}"
        )
    if len(data) == 0:
        raise ValueError(f"the {slot} data holds no transitions")
    first = data[0:1]
    for key, size in ((_OBS_KEY, obs_dim), (_ACTION_KEY, action_dim)):
        value = first.get(key, None)
        if value is None:
            raise ValueError(f"the {slot} data has no {key!r} entry")
        if tuple(value.shape[1:]) != (size,):
            raise ValueError(
                f"the {slot} data's {key!r} has shape {tuple(value.shape[1:])} per transition; "
                f"the env's is ({size},)"
            )


def train_gail(
    make_env: EnvFactory,
    config: GAILConfig,
    out_dir: str | Path,
    *,
    rl_expert: ExpertData | None = None,
    human: ExpertData | None = None,
    alpha: float = 0.5,
    seed: int = 0,
    device: str | torch.device = "cpu",
    logger: Logger | None = None,
    progress: bool = True,
    collector: CollectorConfig | None = None,
    on_batch: Callable[[TensorDictBase, TensorDictModule], None] | None = None,
) -> ProbabilisticActor:
    """Trains a policy by GAIL against an alpha-mixture of RL-expert and human pairs.

    Resumes from ``out_dir/checkpoint.pt`` when present (policy, value, discriminator, both
    optimisers, frame and batch counts); a larger ``total_frames`` extends a finished run. The
    ``alpha``, the sources and the ``policy_update`` of a resumed run must be those it started
    with. A checkpoint is
    written every ``config.checkpoint_every`` frames and at the end.

    Logs, with the frame count as step: ``train/score/*`` (the env's reward, never the
    discriminator's), ``train/disc_reward`` (mean reward the policy saw) and
    ``train/loss_critic`` per batch; with PPO ``train/loss_objective`` (and
    ``train/loss_entropy``), ``train/kl_approx``, ``train/clip_fraction`` and ``train/entropy``
    (when ClipPPOLoss reports them); with TRPO the policy step's ``train/kl`` (exact mean KL from
    the policy before the step), ``train/surrogate_improvement``,
    ``train/expected_improvement``, ``train/step_fraction``, ``train/line_search_steps``,
    ``train/accepted`` and ``train/grad_norm`` (see
    :meth:`~hybrid_torchrl.objectives.TRPOLoss.policy_step`); ``disc/*`` (through :class:`~hybrid_torchrl.trainers.hooks.DiscriminatorAccuracyHook`:
    accuracies per source, mean D per source, entropy, loss) per discriminator step and
    ``train/fps`` at the end.

    Args:
        make_env: ``make_env(num_envs, seed, device) -> EnvBase`` with a flat float
            ``"observation"`` and an ``"action"`` in ``[-1, 1]^d``.
        config: the hyperparameters.
        out_dir: where ``checkpoint.pt``, the final ``policy.pt``, ``config.json`` and
            ``imitation.json`` (alpha, sources, dataset paths) go.
        rl_expert: transitions of the RL expert (source ``"rl_expert"``); needed when
            ``alpha > 0``, not read when ``alpha = 0``.
        human: transitions of the human (source ``"human"`` or, for a scripted stand-in,
            ``"human_proxy"``); needed when ``alpha < 1``, not read when ``alpha = 1``.
        alpha: weight of the RL expert in the discriminator's expert mixture (Eq. (1)).
        seed: seed of torch and of the env (a resumed run reseeds with ``seed + frames``).
        device: device of the networks and of the env's tensors.
        logger: a torchrl logger.
        progress: show a progress bar.
        collector: the collection backend (single process by default; for ``multiprocess`` and
            ``ray`` ``make_env`` must be picklable and ``config.num_envs`` a multiple of the
            number of workers).
        on_batch: called as ``on_batch(batch, discriminator)`` with every collected batch just
            before the policy step trains on it (discriminator reward at ``("next", "reward")``, env reward at
            ``("next", "env_reward")``, advantages written) and the discriminator that scored it.

    Raises:
        ValueError: a needed data source is missing, a dataset's source or shapes do not fit, the
            env's specs do not fit, or a resumed run had another alpha, other sources or another
            policy update.
    """
    alpha = check_alpha(alpha)
    if alpha > 0 and rl_expert is None:
        raise ValueError(f"alpha={alpha} weights the RL expert, so rl_expert data is needed")
    if alpha < 1 and human is None:
        raise ValueError(f"alpha={alpha} weights the human, so human data is needed")
    # A zero-weight source is never sampled: MixedGAILLoss accepts its absence.
    experts: dict[str, ExpertData] = {}
    if alpha > 0:
        experts["rl_expert"] = rl_expert
    if alpha < 1:
        experts["human"] = human
    loop = _GAILLoop(
        make_env,
        config,
        out_dir,
        experts=experts,
        alpha=alpha,
        seed=seed,
        device=torch.device(device),
        logger=logger,
        progress=progress,
        collector=collector,
        on_batch=on_batch,
    )
    return loop.run()


class _GAILLoop(TrainingLoop):
    checkpoint_counters = ("batches",)

    def __init__(
        self,
        make_env: EnvFactory,
        config: GAILConfig,
        out_dir: str | Path,
        *,
        experts: dict[str, ExpertData],
        alpha: float,
        seed: int,
        device: torch.device,
        logger: Logger | None,
        progress: bool,
        collector: CollectorConfig | None,
        on_batch: Callable[[TensorDictBase, TensorDictModule], None] | None,
    ) -> None:
        super().__init__(
            out_dir,
            total_frames=config.total_frames,
            checkpoint_every=config.checkpoint_every,
            description=f"gail alpha={alpha:g}",
            logger=logger,
            progress=progress,
            collector=collector,
        )
        self.make_env, self.config, self.seed, self.device = make_env, config, seed, device
        self.experts, self.alpha = experts, alpha
        self.sources = {slot: data.source for slot, data in experts.items()}
        self.on_batch = on_batch
        self.batches = 0
        """Batches trained on so far, over every resume: the discriminator's schedule."""
        self._ppo_order: torch.Tensor | None = None
        """The order of the next PPO epoch, drawn as the last one ended."""

    def check_checkpoint(self, state: dict[str, Any]) -> None:
        if float(state["alpha"]) != self.alpha or dict(state["sources"]) != self.sources:
            raise ValueError(
                f"{self.checkpoint_file} belongs to a run with alpha={float(state['alpha'])} and "
                f"sources {dict(state['sources'])}; this call has alpha={self.alpha} and sources "
                f"{self.sources}. Use another out_dir (the existing checkpoint is left untouched)."
            )
        # Checkpoints written before the choice existed are PPO runs.
        update = state.get("policy_update", "ppo")
        if update != self.config.policy_update:
            raise ValueError(
                f"{self.checkpoint_file} belongs to a run with policy_update={update!r}; this "
                f"call has policy_update={self.config.policy_update!r}. Use another out_dir (the "
                "existing checkpoint is left untouched)."
            )
        # ... and tanh-Gaussian ones.
        distribution = state.get("policy_distribution", "tanh_normal")
        if distribution != self.config.policy_distribution:
            raise ValueError(
                f"{self.checkpoint_file} belongs to a run with policy_distribution="
                f"{distribution!r}; this call has policy_distribution="
                f"{self.config.policy_distribution!r}. Use another out_dir (the existing "
                "checkpoint is left untouched)."
            )

    def build(self) -> None:
        config, device = self.config, self.device
        torch.manual_seed(self.seed + self.frames_done)

        # env, experts. In one process the episode sums are taken per batch (EpisodeRewardSum),
        # sparing every env step a RewardSum layer; other backends' batches may interleave
        # workers, so their envs keep RewardSum.
        single = (self.backend or CollectorConfig()).backend == "single"
        env = self.open_env(
            self.make_env,
            num_envs=config.num_envs,
            seed=self.seed + self.frames_done,
            device=device,
            wrap=_as_is if single else partial(with_training_transforms, init_tracker=False),
        )
        writes_sums = _EPISODE_REWARD_KEY[-1] in env.observation_spec.keys(True, True)
        self.episode_sums = None if writes_sums or not single else EpisodeRewardSum()
        obs_dim, action_dim = check_continuous_env(env)
        experts = self.experts
        _check_expert(experts.get("rl_expert"), "rl_expert", ("rl_expert",), obs_dim, action_dim)
        _check_expert(experts.get("human"), "human", _HUMAN_SOURCES, obs_dim, action_dim)
        self.d_batch = config.frames_per_batch // config.d_step
        self.expert_buffers = {
            slot: data.replay_buffer(batch_size=self.d_batch) for slot, data in experts.items()
        }

        # networks
        normalize = config.normalize_observations
        policy = make_gail_policy(
            env,
            config.policy_hidden,
            init_log_std=config.init_log_std,
            normalize_observations=normalize,
            weight_init=config.weight_init,
            distribution=config.policy_distribution,
        )
        self.policy = policy.to(device)
        self.squash = check_gaussian_actor(self.policy, "the GAIL trainer")
        value = make_gail_value(
            env,
            config.policy_hidden,
            normalize_observations=normalize,
            weight_init=config.weight_init,
        )
        value = value.to(device)
        self.discriminator = make_discriminator(
            obs_dim,
            action_dim,
            config.adversary_hidden,
            normalize_observations=normalize,
            activation=config.adversary_activation,
            weight_init=config.weight_init,
        )
        self.discriminator = self.discriminator.to(device)
        # The policy's and the value's filters see the same data, as Baselines' shared one does.
        self.policy_filters = _filters(self.policy, value)
        self.discriminator_filters = _filters(self.discriminator)

        # losses, optimisers
        if config.policy_update == "trpo":
            self.trpo_loss = TRPOLoss(
                self.policy,
                value,
                max_kl=config.max_kl,
                cg_iters=config.cg_iters,
                cg_damping=config.cg_damping,
                line_search_steps=config.line_search_steps,
                kl_tolerance=config.kl_tolerance,
                normalize_advantage=config.normalize_advantage,
                fisher_subsample=config.fisher_subsample,
                entropy_coeff=config.policy_entropy_coef,
            )
            # The policy moves by TRPO's step; Adam trains the value function only.
            self.critic_optimizer = fused_adam(value.parameters(), lr=config.vf_lr)
        else:
            ppo_kwargs: dict[str, Any] = {"entropy_bonus": config.policy_entropy_coef > 0}
            if config.policy_entropy_coef > 0:
                ppo_kwargs["entropy_coeff"] = config.policy_entropy_coef
            self.ppo_loss = _GaussianClipPPOLoss(
                self.policy,
                value,
                clip_epsilon=config.clip_epsilon,
                critic_coeff=config.critic_coef,
                loss_critic_type="l2",
                normalize_advantage=config.normalize_advantage,
                # The actor and critic called as they are: functional=True swaps their
                # parameters in and out of the modules at every minibatch.
                functional=False,
                # Nothing logs it (see _PPO_DIAGNOSTICS): two variances per minibatch spared.
                log_explained_variance=False,
                **ppo_kwargs,
            )
            self.policy_optimizer = fused_adam(self.ppo_loss.parameters(), lr=config.policy_lr)
            # What ClipPPOLoss reads from a batch that already holds its advantage: the actor's
            # and critic's inputs, the action and its log-probability, the advantage and the
            # value target. Minibatches index these alone, not the collector's other entries.
            keys = self.ppo_loss.tensor_keys
            self._ppo_keys = list(
                dict.fromkeys(
                    [
                        *self.policy.in_keys,
                        *value.in_keys,
                        keys.action,
                        keys.sample_log_prob,
                        keys.advantage,
                        keys.value_target,
                    ]
                )
            )
        self.advantage = GAE(
            gamma=config.gamma, lmbda=config.gae_lambda, value_network=value, average_gae=False
        )
        self.disc_loss = MixedGAILLoss(
            self.discriminator, alpha=self.alpha, entropy_coef=config.d_entropy_coef
        )
        self.disc_optimizer = fused_adam(self.disc_loss.parameters(), lr=config.d_lr)
        self.reward = DiscriminatorReward(self.discriminator)
        self.score_hook = ScoreHook()
        self.disc_hook = DiscriminatorAccuracyHook()
        (self.out_dir / RUN_FILE).write_text(
            json.dumps(
                {
                    "alpha": self.alpha,
                    "sources": self.sources,
                    "datasets": {
                        slot: str(_dataset_path(data)) for slot, data in self.experts.items()
                    },
                },
                indent=2,
            )
        )

    def checkpoint_components(self) -> dict[str, Stateful]:
        if self.config.policy_update == "trpo":
            policy = {"trpo_loss": self.trpo_loss, "critic_optimizer": self.critic_optimizer}
        else:
            policy = {"ppo_loss": self.ppo_loss, "policy_optimizer": self.policy_optimizer}
        return {**policy, "disc_loss": self.disc_loss, "disc_optimizer": self.disc_optimizer}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "ppo_loss" in state:
            state = {**state, "ppo_loss": _unfunctional(state["ppo_loss"])}
        super().load_state_dict(state)

    def state_dict(self) -> dict[str, Any]:
        # Which run this is, for check_checkpoint; nothing loads it back.
        return {
            **super().state_dict(),
            "alpha": self.alpha,
            "sources": self.sources,
            "policy_update": self.config.policy_update,
            "policy_distribution": self.config.policy_distribution,
        }

    def make_collector(self, remaining_frames: int) -> BaseCollector:
        config = self.config
        backend = self.backend or CollectorConfig()
        # In one process, and with torchrl's MultiSyncCollector (its workers wait for the new
        # weights before each batch), every action of a batch is drawn by the weights train_on
        # starts from, so the draws leave their pre-tanh values and train_on scores the batch
        # in one vectorised pass. An asynchronous collector's batch may come from older
        # weights: its draws keep their own log-probabilities, which PPO's ratio needs.
        on_policy = backend.backend == "single" or backend.sync
        # The same draws as the actor's distribution, without building one per step; GAE and
        # the scores find episode ends by "done", so no trajectory ids either.
        collector = self.training_collector(
            GaussianSampler(self.policy, log_prob=not on_policy),
            remaining_frames,
            frames_per_batch=config.frames_per_batch,
            track_traj_ids=False,
        )
        # TRPO's value-function minibatches of one collected batch, whole ones only (PPO indexes
        # the batch itself)
        trpo = config.policy_update == "trpo"
        self.ppo_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(config.frames_per_batch, device=self.device),
            sampler=SamplerWithoutReplacement(drop_last=trpo),
            batch_size=config.vf_minibatch_size if trpo else config.minibatch_size,
        )
        return collector

    def train_on(self, batch: TensorDictBase) -> dict[str, float]:
        self.batches += 1
        for norm in self.policy_filters:  # Baselines' order: the batch joins ob_rms first
            norm.update(batch.get(_OBS_KEY))
        preimage = batch.pop(PREIMAGE_KEY, None)
        if preimage is not None:  # drawn by these weights, not yet scored (see make_collector)
            params, dist = self.policy.module
            if self.policy_filters:  # the draws' Gaussian under the updated statistics
                with torch.no_grad():
                    params(batch)
            loc, scale = (batch.get(key) for key in params.out_keys)
            batch.set(
                dist.log_prob_key, gaussian_draw_log_prob(preimage, loc, scale, squash=self.squash)
            )
        # Not the collector's postproc: torchrl applies that to the collector's reused buffer,
        # where the first batch's ("next", "env_reward") would survive and DiscriminatorReward,
        # which keeps an existing env reward, would never renew it.
        if self.episode_sums is not None:
            batch = self.episode_sums(batch)  # of the env's reward, before the discriminator's
        batch = self.reward(batch.exclude(_ENV_REWARD_KEY))
        with torch.no_grad():
            self.advantage(batch)
        if self.on_batch is not None:
            self.on_batch(batch, self.discriminator)
        values = self.score_hook(batch)
        data = batch.reshape(-1)
        values.update(self.train_policy(data))
        values["train/disc_reward"] = batch.get(("next", "reward")).float().mean().item()
        if self.batches % self.config.g_step == 0:
            values.update(self.train_discriminator(data))
        return values

    def train_policy(self, data: TensorDictBase) -> dict[str, float]:
        """The policy step on the discriminator-rewarded batch (TRPO or PPO)."""
        if self.config.policy_update == "trpo":
            return self.train_policy_trpo(data)
        return self.train_policy_ppo(data)

    def train_policy_trpo(self, data: TensorDictBase) -> dict[str, float]:
        """One TRPO step of the policy, then ``vf_iters`` epochs of Adam on the value function
        over whole minibatches (Baselines' order); the step's diagnostics and the mean critic
        loss."""
        config = self.config
        info = self.trpo_loss.policy_step(data)
        values = {f"train/{k}": info[k].float().item() for k in _TRPO_DIAGNOSTICS}
        self.ppo_buffer.extend(data)
        minibatches = config.frames_per_batch // config.vf_minibatch_size
        total = 0.0
        for _ in range(config.vf_iters):
            for _ in range(minibatches):
                loss = self.trpo_loss(self.ppo_buffer.sample())["loss_critic"]
                self.critic_optimizer.zero_grad()
                loss.backward()
                if config.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(
                        self.trpo_loss.critic_network.parameters(), config.max_grad_norm
                    )
                self.critic_optimizer.step()
                total += loss.detach().item()
        values["train/loss_critic"] = total / (config.vf_iters * minibatches)
        return values

    def train_policy_ppo(self, data: TensorDictBase) -> dict[str, float]:
        """PPO epochs on the discriminator-rewarded batch; the mean of each loss term."""
        config = self.config
        size = config.minibatch_size
        minibatches = config.frames_per_batch // size
        totals: dict[str, torch.Tensor] = {}
        data = data.select(*self._ppo_keys)
        # Each epoch visits the batch once in a new order, in whole minibatches (SB3's and
        # Baselines' minibatching), by plain indexing. Each order is drawn as the epoch before
        # ends (the next batch's first one too), when torchrl's SamplerWithoutReplacement, which
        # this replaces, drew it: the same draws from the same seed, so runs stay reproducible.
        order = self._ppo_order
        for _ in range(config.ppo_epochs):
            if order is None:
                order = torch.randperm(data.shape[0], device=data.device)
            for index in order[: minibatches * size].split(size):
                losses = self.ppo_loss(data[index])
                terms = [k for k in losses.keys() if k.startswith("loss_")]
                self.policy_optimizer.zero_grad()
                sum(losses[k] for k in terms).backward()
                if config.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(self.ppo_loss.parameters(), config.max_grad_norm)
                self.policy_optimizer.step()
                for k in (*terms, *_PPO_DIAGNOSTICS):
                    if k in losses.keys():
                        value = losses[k].detach().float().mean()
                        totals[k] = totals[k] + value if k in totals else value
            order = torch.randperm(data.shape[0], device=data.device)
        self._ppo_order = order
        # one read of the sums per batch, not one per minibatch
        steps = config.ppo_epochs * minibatches
        return {f"train/{k}": v.item() / steps for k, v in totals.items()}

    def train_discriminator(self, data: TensorDictBase) -> dict[str, float]:
        """``d_step`` Adam steps: the latest policy pairs against the expert mixture; the
        ``disc/*`` diagnostics averaged over them."""
        pairs = data.select(*_PAIR_KEYS)
        order = torch.randperm(pairs.shape[0], device=pairs.device)
        outputs = []
        for part in range(self.config.d_step):
            chosen = order[part * self.d_batch : (part + 1) * self.d_batch]
            groups = {"policy": pairs[chosen]}
            for slot, buffer in self.expert_buffers.items():
                groups[slot] = _pairs(buffer.sample(), pairs, self.device)
            if self.discriminator_filters:
                observations = _filter_sample(groups, self.alpha)
                for norm in self.discriminator_filters:
                    norm.update(observations)
            out = self.disc_loss(TensorDict(groups, batch_size=[]))
            self.disc_optimizer.zero_grad()
            out["loss_discriminator"].backward()
            self.disc_optimizer.step()
            outputs.append(out.detach())
        return self.disc_hook(torch.stack(outputs).mean(dim=0))

    def finish(self) -> ProbabilisticActor:
        torch.save(self.policy.state_dict(), self.out_dir / POLICY_FILE)
        write_config(self.out_dir, self.config)
        return self.policy


def load_gail(
    env: EnvBase,
    out_dir: str | Path,
    config: GAILConfig | None = None,
    device: str | torch.device = "cpu",
) -> ProbabilisticActor:
    """The trained stochastic policy from ``out_dir/policy.pt``, in eval mode.

    Wrap it in :func:`~hybrid_torchrl.modules.deterministic_policy` for its mode (``tanh(loc)``,
    or a plain Gaussian's ``loc`` clipped to the action's bounds) or in :func:`~hybrid_torchrl.modules.sampling_policy` to sample its actions (human-like
    variability).

    Args:
        env: an env with the training env's specs (only its specs are read).
        out_dir: the folder :func:`train_gail` wrote.
        config: the training config; defaults to ``out_dir/config.json``.
        device: where the policy goes.

    Raises:
        FileNotFoundError: ``policy.pt`` (or ``config.json``) is missing.
        ValueError: the env's specs do not fit the saved policy.
    """
    weights, config = trained_run(out_dir, POLICY_FILE, GAILConfig, config, trainer="train_gail")
    obs_dim, action_dim = check_continuous_env(env)
    # The weights say whether the policy has an observation filter: students saved before the
    # filter existed have none, whatever the config's default says now.
    saved = torch.load(weights, map_location="cpu", weights_only=True)
    normalize = any(key.endswith("stats.mean") for key in saved)
    policy = make_gail_policy(
        env,
        config.policy_hidden,
        normalize_observations=normalize,
        distribution=config.policy_distribution,
    )
    fits = f"an env with observation size {obs_dim} and action size {action_dim}"
    return load_trained(policy, weights, device, fits=fits)


def _unfunctional(state: dict[str, Any]) -> dict[str, Any]:
    """A ClipPPOLoss state dict in the ``functional=False`` layout: checkpoints written with
    ``functional=True`` name the networks' parameters ``actor_network_params.*`` and
    ``critic_network_params.*`` instead of ``actor_network.*`` and ``critic_network.*``."""
    renamed = {}
    for key, value in state.items():
        for old, new in (
            ("actor_network_params.", "actor_network."),
            ("critic_network_params.", "critic_network."),
        ):
            if key.startswith(old):
                key = new + key[len(old) :]
                break
        renamed[key] = value
    return renamed


def _as_is(env: EnvBase) -> EnvBase:
    return env


class _GaussianClipPPOLoss(ClipPPOLoss):
    """torchrl's ClipPPOLoss, with the current policy's log-probabilities of the stored actions
    computed by :func:`~hybrid_torchrl.modules.sampler.gaussian_log_prob`.

    ``ClipPPOLoss`` asks the actor for its distribution at every minibatch and scores the
    actions with it: a ``TanhNormal`` (or ``IndependentNormal``) built through tensordict's
    ``get_dist`` (an ``Independent`` ``Normal``, for the first inside a
    ``TransformedDistribution``, broadcasting and transform caches) whose only use here is
    ``log_prob``. That machinery is about a quarter of the Python calls of
    the loss's forward (some 300 of 1,150 a minibatch) on GAIL's small networks. The same
    operations on the actor's ``loc`` and ``scale`` give the same log-probabilities and
    gradients bit for bit. ``_get_cur_log_prob`` is the hook torchrl's PPO losses name for
    custom log-probabilities.

    For the same reason of per-minibatch Python on small networks, the actor's and critic's
    networks are called on their inputs without their ``TensorDictModule`` plumbing
    (:func:`~hybrid_torchrl.modules.sampler.gaussian_params`), and ``forward`` computes
    ClipPPOLoss's objective, clipping, advantage normalisation and critic loss with torchrl's
    operations and helpers but without the diagnostics nothing here reads (see ``forward``).
    The losses, clip fraction and approximate KL are torchrl's bit for bit, and so are their
    gradients (tests compare them with ClipPPOLoss's and train a seeded run both ways). With
    an entropy bonus (which needs the distribution), target parameters, ``functional=True`` or
    any option ``forward`` does not cover it defers to torchrl.
    """

    def __init__(self, actor_network: ProbabilisticActor, *args: Any, **kwargs: Any) -> None:
        squash = check_gaussian_actor(actor_network, "the GAIL trainer's PPO loss")
        super().__init__(actor_network, *args, **kwargs)
        self.squash = squash

    def _get_cur_log_prob(
        self, tensordict: TensorDictBase, params: TensorDictBase | None = None
    ) -> tuple[torch.Tensor, Any, bool]:
        if params is not None or self.functional or self.entropy_bonus:
            return super()._get_cur_log_prob(tensordict, params)
        loc, scale = gaussian_params(self.actor_network, tensordict)
        action = tensordict.get(self.tensor_keys.action)
        if action.requires_grad:
            raise RuntimeError(f"tensordict stored {self.tensor_keys.action} requires grad.")
        log_prob = gaussian_log_prob(loc, scale, action, squash=self.squash)
        # No distribution: ClipPPOLoss reads it for the entropy bonus alone, which is off here.
        return log_prob, None, False

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        # ClipPPOLoss.forward for the losses this trainer builds (a stored advantage, one
        # log-probability per sample, no entropy bonus, target actor, importance-ratio cap,
        # advantage scaling or value clipping): the same operations on the same tensors for
        # the losses and for the clip fraction and kl_approx the trainer logs. torchrl's
        # effective-sample-size and ratio diagnostics (ESS, max_ratio, mean_ratio), which
        # nothing here reads, and its broadcasting checks and per-key reduction pass are left
        # out. Any other configuration runs torchrl's own forward.
        advantage = tensordict.get(self.tensor_keys.advantage, None)
        if (
            advantage is None
            or type(advantage) is not torch.Tensor
            or advantage.shape[:-1] != tensordict.batch_size
            or advantage.shape[-1:] != (1,)
            or self.functional
            or self.entropy_bonus
            or self.delay_actor
            or self.max_importance_ratio is not None
            or self.advantage_norm is not None
            or self.clip_value
            or not self._has_critic
        ):
            return super().forward(tensordict)
        tensordict = tensordict.clone(False)
        advantage = self._maybe_normalize_advantage(advantage, tensordict, update_norm=False)
        log_weight, _, kl_approx, _ = self._log_weight(tensordict, adv_shape=advantage.shape[:-1])
        if log_weight.shape != advantage.shape:
            raise ValueError(
                f"the log-weight has shape {tuple(log_weight.shape)}, the advantage "
                f"{tuple(advantage.shape)}: one log-probability per sample is expected"
            )
        gain1 = log_weight.exp() * advantage
        log_weight_clip = log_weight.clamp(*self._clip_bounds)
        clip_fraction = (log_weight_clip != log_weight).to(log_weight.dtype).mean()
        gain2 = log_weight_clip.exp() * advantage
        gain = torch.stack([gain1, gain2], -1).min(dim=-1).values
        loss_critic, _, _ = self.loss_critic(tensordict)
        return TensorDict(
            {
                "loss_objective": self._reduce_loss(-gain, tensordict).squeeze(-1),
                "clip_fraction": clip_fraction,
                "kl_approx": kl_approx.detach().mean(),
                "loss_critic": self._reduce_loss(loss_critic, tensordict).squeeze(-1),
            }
        )

    def loss_critic(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, None, None]:
        # ClipPPOLoss.loss_critic without value clipping, separate losses, the explained
        # variance or functional parameters: the critic's network called on its inputs (see
        # gaussian_params), then torchrl's distance loss times critic_coeff, as torchrl
        # computes it. The state value is not written back into the minibatch, which nothing
        # reads afterwards.
        critic = self.critic_network
        plain = not (
            self.functional
            or self.separate_losses
            or self.clip_value
            or self.log_explained_variance
            or not self._has_critic
        )
        if not plain or not calls_directly(critic, 1):
            return super().loss_critic(tensordict)
        target_return = tensordict.get(self.tensor_keys.value_target)
        state_value = critic.module(*[tensordict.get(key) for key in critic.in_keys])
        target_return, state_value, _ = self._critic_loss_inputs(target_return, state_value, None)
        loss_value = distance_loss(target_return, state_value, loss_function=self.loss_critic_type)
        return self.critic_coeff * loss_value, None, None


def _filters(*networks: torch.nn.Module) -> list[ObservationNormalizer]:
    return [m for net in networks for m in net.modules() if isinstance(m, ObservationNormalizer)]


def _filter_sample(groups: dict[str, TensorDictBase], alpha: float) -> torch.Tensor:
    """The observations a discriminator step adds to its filter: the policy pairs and as many
    expert pairs, ``alpha`` of them from the RL expert and the rest from the human side (the
    mixture the loss weighs), as Baselines adds its policy and expert minibatches."""
    policy = groups["policy"].get(_OBS_KEY)
    n = policy.shape[0]
    share = {"rl_expert": round(alpha * n)}
    share["human"] = n - share["rl_expert"]
    if "rl_expert" not in groups:
        share["human"] = n
    if "human" not in groups:
        share["rl_expert"] = n
    parts = [policy]
    for slot in ("rl_expert", "human"):
        if slot in groups and share[slot] > 0:
            parts.append(groups[slot].get(_OBS_KEY)[: share[slot]].to(policy.dtype))
    return torch.cat(parts)


def _pairs(sample: TensorDictBase, like: TensorDictBase, device: torch.device) -> TensorDictBase:
    """Expert ``(observation, action)`` pairs with the dtypes of the policy's pairs."""
    out = sample.select(*_PAIR_KEYS)
    return TensorDict(
        {key: out.get(key).to(device=device, dtype=like.get(key).dtype) for key in _PAIR_KEYS},
        batch_size=out.batch_size,
        device=device,
    )


def _dataset_path(data: ExpertData) -> Path:
    dataset = getattr(data, "dataset", data)
    return Path(getattr(dataset, "path", ""))
