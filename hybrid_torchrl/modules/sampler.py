r"""A Gaussian actor's draws in plain tensor operations, for collecting on-policy batches.

A :class:`~torchrl.modules.ProbabilisticActor` over a :class:`~torchrl.modules.TanhNormal` or an
:class:`~torchrl.modules.IndependentNormal` builds a ``torch.distributions`` object at every
step (an ``Independent`` ``Normal``, for the first a ``TransformedDistribution`` too, argument
broadcasting, the transforms' caches) to draw one action. With one env and a small MLP that
machinery, not the network, is most of a collection step. :class:`GaussianSampler` draws the
same action with the same log-probability from the same parameters with a handful of tensor
operations. :func:`gaussian_log_prob` does the same for the log-probability a PPO loss asks of
such an actor for stored actions.

GAIL's policy is one of the two (:func:`~hybrid_torchrl.modules.make_gail_policy`): a
tanh-squashed Gaussian, whose every draw lies inside the action's bounds, or Baselines' plain
Gaussian on the raw action, whose draws the env clips to its bounds.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    InteractionType,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
    interaction_type,
)
from torchrl.modules import IndependentNormal, TanhNormal, ValueOperator
from torchrl.modules.distributions.utils import safeatanh_noeps

__all__ = [
    "GaussianSampler",
    "calls_directly",
    "check_gaussian_actor",
    "PREIMAGE_KEY",
    "gaussian_draw_log_prob",
    "gaussian_log_prob",
    "gaussian_params",
    "normal_log_prob",
    "tanh_normal_draw_log_prob",
    "tanh_normal_log_prob",
]

PREIMAGE_KEY = "action_preimage"
"""Where :class:`GaussianSampler` with ``log_prob=False`` writes each draw's Gaussian value
(before the tanh of a tanh-Gaussian; the action itself for a plain Gaussian)."""

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))
_LOG_2 = math.log(2.0)


class GaussianSampler(TensorDictModuleBase):
    r"""Runs a Gaussian ``ProbabilisticActor`` (tanh-squashed or plain) under
    ``ExplorationType.RANDOM`` without building a distribution: what a collector needs from an
    on-policy actor.

    With :math:`(\mu, \sigma)` from the actor's parameter module and
    :math:`\epsilon \sim \mathcal{N}(0, I)` from torch's global generator, a ``TanhNormal``
    actor draws

    .. math::
        u = \mu + \sigma \epsilon, \qquad a = \tanh(u), \qquad
        \log \pi(a \mid s) = \sum_i \Big[\log \mathcal{N}(u_i; \mu_i, \sigma_i)
            - 2\big(\log 2 - u_i - \mathrm{softplus}(-2 u_i)\big)\Big]

    (the second term is :math:`\log(1 - \tanh^2 u_i)` in its stable form), with ``tanh`` kept
    inside :math:`\pm(1 - \varepsilon)` as torchrl's safe tanh does; an ``IndependentNormal``
    actor draws :math:`a = u` with :math:`\log \pi(a \mid s) = \sum_i \log
    \mathcal{N}(a_i; \mu_i, \sigma_i)`, unbounded (the env clips it, as Baselines' GAIL
    leaves it to the env). These are the operations, in the same order and with the same draws,
    of the distributions' ``rsample`` and ``log_prob``: the same generator state gives
    bit-identical actions and log-probabilities (tests check it). It writes the actor's keys:
    its parameter module's outputs (``"loc"``, ``"scale"``), the action and the
    log-probability.

    Under any other exploration type (``DETERMINISTIC``, ``MEAN``, ``MODE``; and the actor's
    own default when none is set) it calls the actor itself, whose ``safe`` projection (if it
    has one) then keeps the action inside the spec. It runs without gradients: the policy
    losses compute their own log-probabilities from the stored actions. It holds the actor as a
    submodule, so its parameters and ``state_dict`` are the actor's (a collector's weight
    updates reach the actor).

    Args:
        actor: a ``ProbabilisticActor`` of a parameter module (one ``TensorDictModule`` writing
            ``loc`` and ``scale``) and a ``TanhNormal`` on ``[-1, 1]`` or an
            ``IndependentNormal`` (without ``tanh_loc``), with ``return_log_prob``, as
            :func:`~hybrid_torchrl.modules.make_gail_policy` builds.
        log_prob: whether each draw's log-probability is written. ``False`` writes the draw's
            Gaussian value :math:`u` at :data:`PREIMAGE_KEY` instead, and leaves the scoring to
            a caller that scores a whole batch at once with :func:`gaussian_draw_log_prob`
            (GAIL's trainer, whose collected batch is all drawn by the current weights): the
            same formula on the same values in one vectorised pass, instead of a dozen small
            ops at every step. Only float rounding differs (over a batch torch vectorises
            ``softplus`` and ``log``).

    Raises:
        ValueError: the actor is not of that form (another distribution or bounds, extra
            distribution arguments, several samples, its own generator).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.envs import ExplorationType, set_exploration_type
        >>> from torchrl.modules import ProbabilisticActor, TanhNormal
        >>> from tensordict.nn.distributions import NormalParamExtractor
        >>> net = torch.nn.Sequential(torch.nn.Linear(3, 4), NormalParamExtractor())
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(net, ["observation"], ["loc", "scale"]),
        ...     in_keys=["loc", "scale"], distribution_class=TanhNormal, return_log_prob=True)
        >>> sampler = GaussianSampler(actor)
        >>> td = TensorDict({"observation": torch.randn(5, 3)}, batch_size=[5])
        >>> with set_exploration_type(ExplorationType.RANDOM):
        ...     _ = torch.manual_seed(0); fast = sampler(td.clone())
        ...     _ = torch.manual_seed(0); slow = actor(td.clone())
        >>> bool((fast["action"] == slow["action"]).all())
        True
        >>> bool((fast["action_log_prob"] == slow["action_log_prob"]).all())
        True
    """

    def __init__(self, actor: ProbabilisticTensorDictSequential, *, log_prob: bool = True) -> None:
        super().__init__()
        self.squash = check_gaussian_actor(actor, "GaussianSampler")
        if not isinstance(log_prob, bool):
            raise ValueError(f"log_prob must be True or False, got {log_prob!r}")
        self.log_prob = log_prob
        params, dist = actor.module
        self.actor = actor  # the only submodule: the state dict is the actor's
        self._default_interaction = dist.default_interaction_type
        self._action_key = dist.dist_sample_keys[0]
        self._log_prob_key = dist.log_prob_key
        self._direct = calls_directly(params, 2)
        self.in_keys = list(actor.in_keys)
        self.out_keys = [
            *params.out_keys,
            self._action_key,
            self._log_prob_key if log_prob else PREIMAGE_KEY,
        ]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if (interaction_type() or self._default_interaction) is not InteractionType.RANDOM:
            tensordict = self.actor(tensordict)
            if not self.log_prob:
                # The same keys on every path: a collector allocates its batches from one call
                # of the policy, made outside its rollout's exploration type.
                action = tensordict.get(self._action_key).detach()
                tensordict.set(PREIMAGE_KEY, _safe_atanh(action) if self.squash else action)
            return tensordict
        with torch.no_grad():
            params = self.actor.module[0]
            loc_key, scale_key = params.out_keys
            loc, scale = _loc_scale(params, tensordict, self._direct)
            tensordict.set(loc_key, loc)
            tensordict.set(scale_key, scale)
            # torch.distributions.Normal broadcasts loc and scale, then rsample draws
            # empty(shape).normal_(): the same draws from the same generator state.
            loc, scale = torch.broadcast_tensors(loc, scale)
            eps = torch.empty(loc.shape, dtype=loc.dtype, device=loc.device).normal_()
            preimage = loc + eps * scale
            if self.squash:
                limit = 1.0 - torch.finfo(preimage.dtype).resolution
                action = preimage.tanh().clamp(-limit, limit)
            else:
                action = preimage
            tensordict.set(self._action_key, action)
            if self.log_prob:
                tensordict.set(
                    self._log_prob_key,
                    gaussian_draw_log_prob(preimage, loc, scale, squash=self.squash),
                )
            else:
                tensordict.set(PREIMAGE_KEY, preimage)
        return tensordict


def gaussian_draw_log_prob(
    preimage: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor, *, squash: bool
) -> torch.Tensor:
    """The log-probability of a :class:`GaussianSampler` draw from its Gaussian value
    ``preimage``: :func:`tanh_normal_draw_log_prob` for a tanh-Gaussian (``squash``), the
    Gaussian's own log-density (summed over the last dimension) otherwise. ``[*B]``."""
    if squash:
        return tanh_normal_draw_log_prob(preimage, loc, scale)
    return _normal_log_density(preimage, loc, scale)


def gaussian_log_prob(
    loc: torch.Tensor, scale: torch.Tensor, action: torch.Tensor, *, squash: bool
) -> torch.Tensor:
    """The log-probability of stored actions under a Gaussian actor's ``(loc, scale)``:
    :func:`tanh_normal_log_prob` for a tanh-Gaussian (``squash``), :func:`normal_log_prob`
    otherwise. ``[*B]``."""
    if squash:
        return tanh_normal_log_prob(loc, scale, action)
    return normal_log_prob(loc, scale, action)


def normal_log_prob(loc: torch.Tensor, scale: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    r"""The log-probability of ``action`` under ``IndependentNormal(loc, scale)``, over the last
    dimension, in plain tensor operations:

    .. math::
        \log \pi(a) = \sum_i \Big[-\frac{(a_i - \mu_i)^2}{2 \sigma_i^2} - \log \sigma_i
            - \log \sqrt{2 \pi}\Big]

    ``Normal.log_prob``'s operations in its order after broadcasting ``loc`` and ``scale``, then
    ``Independent``'s sum: the same values and gradients bit for bit (tests check both).

    Args:
        loc: the Gaussian's mean, ``[*B, d]``.
        scale: its standard deviation, broadcastable to ``loc``.
        action: actions, ``[*B, d]`` (not bounded).

    Returns:
        ``[*B]`` log-probabilities.
    """
    loc, scale = torch.broadcast_tensors(loc, scale)
    return _normal_log_density(action, loc, scale)


def tanh_normal_draw_log_prob(
    preimage: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor
) -> torch.Tensor:
    r"""The log-probability of the draw :math:`a = \tanh(u)` from its pre-tanh value ``u``
    (``preimage``), over the last dimension, as ``TanhNormal``'s ``rsample_and_log_prob``
    computes it:

    .. math::
        \log \pi(a) = \sum_i \Big[\log \mathcal{N}(u_i; \mu_i, \sigma_i)
            - 2\big(\log 2 - u_i - \mathrm{softplus}(-2 u_i)\big)\Big]

    Unlike :func:`tanh_normal_log_prob`, which recovers :math:`u` from the action by
    ``atanh``, this reads the exact :math:`u`, which for a saturated action the float32
    ``tanh`` no longer holds.

    Args:
        preimage: the pre-tanh draws ``u``, ``[*B, d]``.
        loc: the Gaussian's mean, broadcastable to ``preimage``.
        scale: its standard deviation, broadcastable to ``preimage``.

    Returns:
        ``[*B]`` log-probabilities.
    """
    return _normal_log_density(preimage, loc, scale) - _tanh_log_jacobian(preimage)


def check_gaussian_actor(actor: ProbabilisticTensorDictSequential, user: str) -> bool:
    """Checks that ``actor`` is a ``ProbabilisticActor`` of one parameter ``TensorDictModule``
    (writing ``loc`` and ``scale``) and either a ``TanhNormal`` on ``[-1, 1]`` or an
    ``IndependentNormal`` without ``tanh_loc``, with ``return_log_prob``: the forms whose draws
    :class:`GaussianSampler` and whose log-probabilities :func:`gaussian_log_prob` reproduce.

    Args:
        actor: the actor to check.
        user: who asks, for the error message.

    Returns:
        whether the Gaussian is tanh-squashed (``TanhNormal``).

    Raises:
        ValueError: the actor is not of that form (another distribution or bounds, extra
            distribution arguments, several samples, its own generator).
    """
    modules = list(getattr(actor, "module", []))
    if len(modules) != 2 or not isinstance(modules[0], TensorDictModule):
        raise ValueError(
            f"{user} needs a ProbabilisticActor of one parameter TensorDictModule "
            f"and its distribution module, got {type(actor).__name__}"
        )
    params, dist = modules
    problems = []
    squash = dist.distribution_class is TanhNormal
    kwargs = dict(dist.distribution_kwargs)
    if squash:
        for name, bound in (("low", -1.0), ("high", 1.0)):
            value = kwargs.pop(name, bound)
            if not bool((torch.as_tensor(value) == bound).all()):
                problems.append(f"{name}={value}")
    elif dist.distribution_class is IndependentNormal:
        if kwargs.pop("tanh_loc", False):
            problems.append("tanh_loc=True")
        kwargs.pop("upscale", None)  # read only with tanh_loc
    else:
        problems.append(f"distribution {getattr(dist.distribution_class, '__name__', '?')}")
    if kwargs:
        problems.append(f"distribution kwargs {sorted(kwargs)}")
    if not dist.return_log_prob:
        problems.append("return_log_prob=False")
    if dist.num_samples is not None:
        problems.append(f"num_samples={dist.num_samples}")
    if getattr(dist, "_generator", None) is not None:
        problems.append("a generator of its own")
    if list(dist.in_keys) != list(params.out_keys) or len(dist.in_keys) != 2:
        problems.append(f"distribution in_keys {dist.in_keys} from {params.out_keys}")
    if len(dist.dist_sample_keys) != 1:
        problems.append(f"sample keys {dist.dist_sample_keys}")
    if problems:
        raise ValueError(
            f"{user} draws a TanhNormal on [-1, 1] or an IndependentNormal with its "
            f"log-probability and nothing else; this actor has {', '.join(map(str, problems))}"
        )
    return squash


def tanh_normal_log_prob(
    loc: torch.Tensor, scale: torch.Tensor, action: torch.Tensor
) -> torch.Tensor:
    r"""The log-probability of ``action`` under ``TanhNormal(loc, scale)`` on ``[-1, 1]``, over
    the last dimension, in plain tensor operations.

    .. math::
        u = \operatorname{atanh}(a), \qquad
        \log \pi(a) = \sum_i \Big[\log \mathcal{N}(u_i; \mu_i, \sigma_i)
            - 2\big(\log 2 - u_i - \mathrm{softplus}(-2 u_i)\big)\Big]

    with :math:`a` clamped inside :math:`\pm(1 - \varepsilon)` before the ``atanh`` (torchrl's
    safe inverse tanh). These are the operations, in the same order, that
    ``TanhNormal(loc, scale).log_prob(action)`` runs through ``TransformedDistribution``,
    ``Independent`` and ``Normal``: the same values and, through ``loc`` and ``scale``, the same
    gradients bit for bit (tests check both), without building the distribution objects.

    Args:
        loc: the pre-tanh Gaussian's mean, ``[*B, d]``.
        scale: its standard deviation, broadcastable to ``loc``.
        action: actions in ``[-1, 1]``, ``[*B, d]``.

    Returns:
        ``[*B]`` log-probabilities.
    """
    # TransformedDistribution.log_prob: the inverse transform (torchrl's safe atanh), minus its
    # log-Jacobian summed over the event dimension, plus the base distribution's log-density.
    # safeatanh_noeps's autograd.Function (argument binding through inspect.signature at every
    # call) only matters when a gradient reaches the action; otherwise its forward alone.
    preimage = safeatanh_noeps(action) if action.requires_grad else _safe_atanh(action)
    jacobian = _tanh_log_jacobian(preimage)
    # Normal broadcasts its parameters; Independent sums its log-density over the event dim.
    loc, scale = torch.broadcast_tensors(loc, scale)
    return (0.0 - jacobian) + _normal_log_density(preimage, loc, scale)


def gaussian_params(
    actor: ProbabilisticTensorDictSequential, tensordict: TensorDictBase
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``loc`` and ``scale`` a Gaussian actor (as :func:`check_gaussian_actor` accepts)
    gives for the inputs in ``tensordict``, which it leaves as it is.

    A plain ``TensorDictModule`` parameter module's network is called on its inputs directly:
    the same call on the same tensors as the module's own forward, without its key plumbing
    (checks, the input and output loops, writing the outputs), which on GAIL's small networks
    costs about half as much again as the network. Any other parameter module is called as it
    is.
    """
    params = actor.module[0]
    return _loc_scale(params, tensordict, calls_directly(params, 2))


def calls_directly(module: TensorDictModule, outputs: int) -> bool:
    """Whether ``module``'s forward is exactly "read the in_keys, call the network, write its
    ``outputs`` outputs at the out_keys" (a plain ``TensorDictModule`` or torchrl
    ``ValueOperator``, without hooks, keyword inputs, a method or a new output tensordict), so
    that calling ``module.module`` on the inputs gives what the module writes."""
    return (
        type(module) in (TensorDictModule, ValueOperator)
        and module._kwargs is None
        and module.method is None
        and module.inplace is True
        and list(module.out_keys_source) == list(module.out_keys)
        and len(module.out_keys) == outputs
        and not module._forward_hooks
        and not module._forward_pre_hooks
        and isinstance(module.module, torch.nn.Module)
    )


def _loc_scale(
    params: TensorDictModule, tensordict: TensorDictBase, direct: bool
) -> tuple[torch.Tensor, torch.Tensor]:
    if direct:
        out = params.module(*[tensordict.get(key) for key in params.in_keys])
        if type(out) is tuple and len(out) == 2:
            return out
        raise ValueError(
            f"the actor's parameter network returned {type(out).__name__}, not (loc, scale)"
        )
    params(tensordict)
    loc_key, scale_key = params.out_keys
    return tensordict.get(loc_key), tensordict.get(scale_key)


def _normal_log_density(x: torch.Tensor, loc: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """``Normal(loc, scale).log_prob(x)`` summed over the last dimension, in its operations."""
    return (-((x - loc) ** 2) / (2 * scale**2) - scale.log() - _LOG_SQRT_2PI).sum(-1)


def _tanh_log_jacobian(preimage: torch.Tensor) -> torch.Tensor:
    """``log |d tanh(u) / du|`` summed over the last dimension, as torch's ``TanhTransform``
    computes it (``2 (log 2 - u - softplus(-2u))``)."""
    return (2.0 * (_LOG_2 - preimage - torch.nn.functional.softplus(-2.0 * preimage))).sum(-1)


def _safe_atanh(action: torch.Tensor) -> torch.Tensor:
    r"""torchrl's ``safeatanh_noeps`` forward: ``atanh`` of the action kept inside
    :math:`\pm(1 - \varepsilon)`, without its autograd.Function (for tensors no gradient
    reaches)."""
    limit = 1.0 - torch.finfo(action.dtype).resolution
    return action.clamp(-limit, limit).atanh()
