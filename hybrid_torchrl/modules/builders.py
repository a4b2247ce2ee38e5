"""The networks each trainer builds, as torchrl modules with their keys.

One builder per network, so a trainer and its loader build the same thing: a loader that builds
the network anew and loads saved weights into it relies on that. Each takes plain sizes (or the
env whose specs it reads) rather than a trainer's config, so that these modules depend on torch,
torchrl and tensordict only.
"""

from __future__ import annotations

from collections.abc import Sequence

from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.data import TensorSpec
from torchrl.envs import EnvBase
from torchrl.modules import (
    MLP,
    IndependentNormal,
    ProbabilisticActor,
    QValueActor,
    TanhNormal,
    ValueOperator,
)

from hybrid_torchrl.modules.networks import (
    STUDENT_HEADS,
    DiscretePolicyNet,
    Discriminator,
    FactoredPolicyNet,
    ObservationNormalizer,
    normc_,
)

__all__ = [
    "make_ddpg_actor",
    "make_ddpg_critic",
    "make_discriminator",
    "make_gail_policy",
    "make_gail_value",
    "make_q_network",
    "make_student",
]

_OBS_KEY = "observation"
_ACTION_KEY = "action"

WEIGHT_INITS = ("baselines", "pytorch")
"""How the GAIL networks start: ``"baselines"`` as OpenAI Baselines' GAIL (policy and value:
``normc`` rows, the action mean's layer at 0.01; discriminator: Glorot-uniform weights, as
TensorFlow's ``fully_connected``; zero biases throughout), ``"pytorch"`` as ``nn.Linear``
leaves them."""

POLICY_DISTRIBUTIONS = ("tanh_normal", "normal")
"""GAIL's action distribution: ``"tanh_normal"``, a Gaussian squashed by ``tanh`` into the
action's bounds (torchrl's ``TanhNormal``), or ``"normal"``, Baselines' plain Gaussian on the
raw action (torchrl's ``IndependentNormal``), whose draws the env clips to its bounds and whose
mean is clipped by the actor's ``safe`` projection when it acts deterministically."""


def make_q_network(
    env: EnvBase,
    *,
    obs_key: str = _OBS_KEY,
    hidden: Sequence[int] = (512,),
    cnn: str = "nature",
    dueling: bool = False,
) -> QValueActor:
    """The DQN teacher: a :class:`~torchrl.modules.QValueActor` over ``env``'s ``obs_key``.

    Writes ``"action_value"``, ``"chosen_action_value"`` and the greedy ``"action"``.

    Args:
        env: a batched env with a categorical action; only its specs are read.
        obs_key: the observation the network reads (frames ``[C, S, S]`` or a vector).
        hidden: hidden widths (for frames: the width after the conv torso).
        cnn: the frame torso's layout (:data:`~hybrid_torchrl.modules.CNN_LAYOUTS`).
        dueling: end in the value and advantage streams of a dueling network
            (:class:`~hybrid_torchrl.modules.networks.DiscretePolicyNet`).
    """
    obs_shape = env.observation_spec[obs_key].shape[env.batch_dims :]
    n_actions = env.action_spec.space.n
    net = DiscretePolicyNet(obs_shape, n_actions, hidden=list(hidden), cnn=cnn, dueling=dueling)
    return QValueActor(net, in_keys=[obs_key], spec=env.action_spec_unbatched)


def make_student(
    obs_shape: Sequence[int],
    n_actions: int,
    *,
    obs_key: str = _OBS_KEY,
    hidden: Sequence[int] = (512,),
    dropout: float = 0.5,
    cnn: str = "nature",
    head: str = "joint",
    rest_action: int | None = None,
) -> TensorDictModule:
    """The discrete student: action logits at ``"logits"`` from ``obs_key``.

    Dropout acts in training mode only; call ``.eval()`` before it plays.

    Args:
        obs_shape: one observation's shape, ``(C, S, S)`` frames or ``(D,)``.
        n_actions: number of discrete actions.
        obs_key: the observation the network reads.
        hidden: hidden widths.
        dropout: dropout after each hidden layer (the paper's 0.5).
        cnn: the frame torso's layout.
        head: ``"joint"``: one softmax over the actions from the whole observation
            (:class:`~hybrid_torchrl.modules.networks.DiscretePolicyNet`); ``"factored"``: rest or
            move from the frame stack, the move's direction from the last frame
            (:class:`~hybrid_torchrl.modules.networks.FactoredPolicyNet`, whose logits are
            log-probabilities).
        rest_action: the game's rest (no-op) action; the factored head needs it.

    Raises:
        ValueError: ``head`` is not one of
            :data:`~hybrid_torchrl.modules.networks.STUDENT_HEADS`, or ``"factored"`` without a
            ``rest_action`` or on observations that are not frames.
    """
    if head == "joint":
        net: nn.Module = DiscretePolicyNet(
            obs_shape, n_actions, hidden=list(hidden), dropout=dropout, cnn=cnn
        )
    elif head == "factored":
        if rest_action is None:
            raise ValueError(
                "student.head='factored' needs the game's rest action (rest_action), got None"
            )
        net = FactoredPolicyNet(
            obs_shape,
            n_actions,
            rest_action=rest_action,
            hidden=list(hidden),
            dropout=dropout,
            cnn=cnn,
        )
    else:
        raise ValueError(f"student.head must be one of {STUDENT_HEADS}, got {head!r}")
    return TensorDictModule(net, in_keys=[obs_key], out_keys=["logits"])


def make_ddpg_actor(obs_dim: int, action_dim: int, hidden: Sequence[int]) -> TensorDictModule:
    """DDPG's deterministic actor ``mu(s)``: an MLP with a tanh output, writing ``"action"``."""
    net = nn.Sequential(
        MLP(
            in_features=obs_dim,
            out_features=action_dim,
            num_cells=list(hidden),
            activation_class=nn.ReLU,
        ),
        nn.Tanh(),
    )
    return TensorDictModule(net, in_keys=[_OBS_KEY], out_keys=[_ACTION_KEY])


def make_ddpg_critic(obs_dim: int, action_dim: int, hidden: Sequence[int]) -> ValueOperator:
    """DDPG's critic ``Q(s, a)``: an MLP over the concatenated pair, writing
    ``"state_action_value"``."""
    net = MLP(
        in_features=obs_dim + action_dim,
        out_features=1,
        num_cells=list(hidden),
        activation_class=nn.ReLU,
    )
    return ValueOperator(net, in_keys=[_OBS_KEY, _ACTION_KEY])


def make_gail_policy(
    env: EnvBase,
    hidden: Sequence[int],
    *,
    init_log_std: float = 0.0,
    normalize_observations: bool = False,
    weight_init: str = "pytorch",
    distribution: str = "tanh_normal",
) -> ProbabilisticActor:
    """GAIL's stochastic policy: a Gaussian from an MLP (tanh), tanh-squashed into the action's
    bounds or plain (Baselines'), as ``distribution`` says.

    The standard deviation is state-independent (a learned vector), as in Baselines' MLP policy.
    Writes ``"loc"``, ``"scale"``, ``"action"`` and the action's log-probability. A plain
    Gaussian's actor is ``safe``: whatever it returns through its own forward (its mean when it
    acts deterministically, a draw under ``sampling_policy``) is clipped to the action's bounds,
    the action the env applies; training's draws (:class:`~hybrid_torchrl.modules.GaussianSampler`)
    stay raw, as Baselines' policy feeds them to its discriminator and its env.

    Args:
        env: an env with a flat ``"observation"`` and a bounded continuous ``"action"``; only its
            specs are read.
        hidden: hidden widths.
        init_log_std: initial log standard deviation of the pre-tanh Gaussian.
        normalize_observations: put an :class:`~hybrid_torchrl.modules.ObservationNormalizer`
            (clipped to +-5, Baselines' ``obfilter``) in front of the MLP, as the first layer of
            the parameter module; its statistics change only when a trainer updates them.
        weight_init: one of :data:`WEIGHT_INITS`.
        distribution: one of :data:`POLICY_DISTRIBUTIONS`.
    """
    _check_weight_init(weight_init)
    if distribution not in POLICY_DISTRIBUTIONS:
        raise ValueError(
            f"distribution must be one of {POLICY_DISTRIBUTIONS}, got {distribution!r}"
        )
    obs_dim = _vector_size(env, _OBS_KEY)
    spec: TensorSpec = env.action_spec_unbatched
    action_dim = int(spec.shape[-1])
    mlp = MLP(
        in_features=obs_dim,
        out_features=action_dim,
        num_cells=list(hidden),
        activation_class=nn.Tanh,
    )
    if weight_init == "baselines":
        _normc_mlp(mlp, last_std=0.01)
    net = nn.Sequential(
        *_observation_filter(obs_dim, normalize_observations),
        mlp,
        AddStateIndependentNormalScale(action_dim, init_value=init_log_std),
    )
    module = TensorDictModule(net, in_keys=[_OBS_KEY], out_keys=["loc", "scale"])
    if distribution == "normal":
        return ProbabilisticActor(
            module,
            in_keys=["loc", "scale"],
            spec=spec,
            distribution_class=IndependentNormal,
            return_log_prob=True,
            safe=True,
        )
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        distribution_kwargs={"low": spec.space.low, "high": spec.space.high},
        return_log_prob=True,
    )


def make_gail_value(
    env: EnvBase,
    hidden: Sequence[int],
    *,
    normalize_observations: bool = False,
    weight_init: str = "pytorch",
) -> ValueOperator:
    """GAIL's critic ``V(s)`` (an MLP, tanh), writing ``"state_value"``; with
    ``normalize_observations`` behind the same filter as :func:`make_gail_policy`'s (Baselines'
    value function shares its policy's ``obfilter``); ``weight_init`` one of
    :data:`WEIGHT_INITS`."""
    _check_weight_init(weight_init)
    obs_dim = _vector_size(env, _OBS_KEY)
    net = MLP(
        in_features=obs_dim,
        out_features=1,
        num_cells=list(hidden),
        activation_class=nn.Tanh,
    )
    if weight_init == "baselines":
        _normc_mlp(net, last_std=1.0)
    if normalize_observations:
        net = nn.Sequential(*_observation_filter(obs_dim, True), net)
    return ValueOperator(net, in_keys=[_OBS_KEY])


def make_discriminator(
    obs_dim: int,
    action_dim: int,
    hidden: int,
    *,
    normalize_observations: bool = False,
    activation: str = "relu",
    weight_init: str = "pytorch",
) -> TensorDictModule:
    """The discriminator ``f_w(s, a)`` (two hidden layers), raw logits at ``"d_logits"``; with
    ``normalize_observations`` its observations pass an unclipped
    :class:`~hybrid_torchrl.modules.ObservationNormalizer` (Baselines' ``TransitionClassifier``).
    ``activation``: the hidden layers' (``"tanh"`` in Baselines, see
    :class:`~hybrid_torchrl.modules.Discriminator`); ``weight_init`` one of
    :data:`WEIGHT_INITS`.
    """
    _check_weight_init(weight_init)
    net = Discriminator(
        obs_dim,
        action_dim,
        hidden=(hidden, hidden),
        normalize_observations=normalize_observations,
        activation=activation,
    )
    if weight_init == "baselines":
        for layer in net.modules():
            if isinstance(layer, nn.Linear):
                nn.init.xavier_uniform_(layer.weight)
                nn.init.zeros_(layer.bias)
    return TensorDictModule(net, in_keys=[_OBS_KEY, _ACTION_KEY], out_keys=["d_logits"])


def _check_weight_init(weight_init: str) -> None:
    if weight_init not in WEIGHT_INITS:
        raise ValueError(f"weight_init must be one of {WEIGHT_INITS}, got {weight_init!r}")


def _normc_mlp(mlp: nn.Module, *, last_std: float) -> None:
    """Baselines' MLP policy and value start: hidden layers ``normc(1)``, the last
    ``normc(last_std)``."""
    layers = [layer for layer in mlp.modules() if isinstance(layer, nn.Linear)]
    for layer in layers[:-1]:
        normc_(layer, 1.0)
    normc_(layers[-1], last_std)


def _observation_filter(obs_dim: int, on: bool) -> list[nn.Module]:
    """Baselines' policy and value ``obfilter``: ``clip((s - mean) / std, -5, 5)``."""
    return [ObservationNormalizer(obs_dim, clip=5.0)] if on else []


def _vector_size(env: EnvBase, key: str) -> int:
    return int(env.observation_spec[key].shape[-1])
