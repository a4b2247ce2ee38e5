"""Trust Region Policy Optimization (Schulman et al., 2015) as a torchrl loss: the policy step of
the paper's Algorithm 3 (step 6: "take a policy step ... using the TRPO rule")."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import ProbabilisticTensorDictSequential, TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torch import distributions as d
from torchrl.objectives import LossModule
from torchrl.objectives.utils import ValueEstimators, dispatch_value_estimator

from hybrid_torchrl.objectives.common import check_reduction, reduce, require

__all__ = ["TRPOLoss", "conjugate_gradient"]

_NAME = "TRPOLoss"


def conjugate_gradient(
    fvp: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    *,
    iterations: int,
    residual_tol: float = 1e-10,
) -> torch.Tensor:
    """Approximately solves :math:`F x = b` for a symmetric positive-definite ``F`` given only
    products ``fvp(v) = F v``: at most ``iterations`` conjugate-gradient steps from ``x = 0``,
    stopping early once the squared residual falls below ``residual_tol`` (exact after
    ``len(b)`` steps in exact arithmetic)."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rdotr = r.dot(r)
    for _ in range(iterations):
        if rdotr < residual_tol:
            break
        z = fvp(p)
        step = rdotr / p.dot(z)
        x = x + step * p
        r = r - step * z
        new_rdotr = r.dot(r)
        p = r + (new_rdotr / rdotr) * p
        rdotr = new_rdotr
    return x


class TRPOLoss(LossModule):
    r"""TRPO: a KL-constrained natural-gradient policy step and a regressed value function.

    The policy step maximises the importance-sampled surrogate within a trust region around the
    policy :math:`\pi_{old}` that collected the batch:

    .. math::
        \max_\theta\; L(\theta) = \hat{\mathbb{E}}\Big[
            \frac{\pi_\theta(a|s)}{\pi_{old}(a|s)}\, \hat A(s, a)\Big] + c_H\, \hat{\mathbb{E}}[H(\pi_\theta(\cdot|s))]
        \quad \text{s.t.}\quad
        \bar D_{KL}(\theta) = \hat{\mathbb{E}}_s\big[D_{KL}(\pi_{old}(\cdot|s)\,\|\,\pi_\theta(\cdot|s))\big]
            \le \delta .

    With :math:`g = \nabla_\theta L` at :math:`\theta_{old}` and :math:`F` the Hessian of
    :math:`\bar D_{KL}` there (the Fisher information matrix of the policy, damped:
    :math:`F + \lambda I`), the quadratic model of the constraint gives the natural step

    .. math::
        s = F^{-1} g, \qquad
        \Delta\theta = \sqrt{\frac{2\delta}{s^\top F s}}\; s ,

    :math:`s` found by :func:`conjugate_gradient` from Fisher-vector products
    :math:`F v = \nabla_\theta\big((\nabla_\theta \bar D_{KL})^\top v\big) + \lambda v`
    (double back-propagation; :math:`F` is never formed). A backtracking line search then
    tries :math:`\theta_{old} + \beta^k \Delta\theta` for :math:`k = 0, 1, \dots` and keeps the
    first with a finite surrogate that improves (:math:`L > L(\theta_{old})`) and
    :math:`\bar D_{KL} \le \kappa\,\delta`; if none does, the parameters are restored bit for
    bit. This is OpenAI Baselines' ``trpo_mpi``, the policy step of the GAIL the paper's authors
    ran; Baselines accepts :math:`\kappa = 1.5` and an unchanged surrogate, this loss defaults
    to :math:`\kappa = 1` (the constraint holds exactly) and a strict improvement.

    **How this fits the LossModule contract.** A TRPO policy step is no gradient step on a loss,
    so it cannot be an optimiser's step on a ``loss_*`` term:

    * :meth:`forward` returns ``"loss_critic"``, the value regression
      :math:`\hat{\mathbb{E}}[(V_\phi(s) - \hat R)^2]` on the value target
      (Baselines fits it with Adam for ``vf_iters`` epochs of minibatches after each policy
      step). An optimiser over :attr:`critic_network`'s parameters trains it as any torchrl
      loss is trained, torchrl's ``Trainer`` included.
    * :meth:`policy_step` performs the constrained natural-gradient update of
      :attr:`actor_network`'s parameters in place, under ``torch.no_grad`` for the writes, and
      returns a TensorDict of detached diagnostics. Call it once per collected batch, before
      the critic's epochs (Baselines' order), on the whole batch.

    The actor and the critic stay plain submodules (like ``PPOLoss(functional=False)``): the
    step writes into the actor's parameters, and no parameter may be shared between the two.

    Advantages and value targets are read at ``"advantage"`` and ``"value_target"``; when the
    input has no advantage, the value estimator (torchrl's
    :class:`~torchrl.objectives.value.GAE` by default, see :meth:`make_value_estimator`) writes
    both first, as in torchrl's PPO and A2C losses.

    Args:
        actor_network: a probabilistic actor (e.g. :class:`~torchrl.modules.ProbabilisticActor`)
            whose ``get_dist`` gives :math:`\pi_\theta(\cdot|s)`; its distributions need a
            registered :func:`torch.distributions.kl_divergence` (torchrl's ``TanhNormal``,
            ``Normal``, ``Categorical`` ... have one).
        critic_network: writes :math:`V_\phi(s)` at ``"state_value"``.

    Keyword Args:
        max_kl: :math:`\delta > 0`, the trust region's radius in mean KL. Default 0.01
            (Baselines' TRPO-GAIL).
        cg_iters: conjugate-gradient iterations, ``>= 1``. Default 10 (Baselines).
        cg_damping: :math:`\lambda \ge 0` added to the Fisher matrix. Default 0.1 (Baselines'
            TRPO-GAIL ``run_mujoco.py``).
        line_search_steps: candidate steps the line search tries, ``>= 1``. Default 10
            (Baselines).
        backtrack_ratio: :math:`\beta \in (0, 1)`. Default 0.5 (Baselines).
        kl_tolerance: :math:`\kappa > 0`. Default 1.0 (Baselines: 1.5).
        entropy_coeff: :math:`c_H \ge 0`, the entropy bonus in the surrogate; it needs a
            distribution with an analytic entropy (not ``TanhNormal``). Default 0 (Baselines'
            GAIL ``policy_entcoeff``).
        normalize_advantage: standardise the advantages over the batch (mean 0, population
            standard deviation 1) before the step. Default ``True`` (Baselines).
        fisher_subsample: the Fisher-vector products use every ``fisher_subsample``-th sample
            of the (flattened) batch, a cheaper estimate of :math:`F`. Default 1 (all;
            Baselines uses 5).
        reduction: of ``"loss_critic"``: ``"mean"`` (default), ``"sum"`` or ``"none"``.

    Input of :meth:`forward`: the critic's inputs and ``"value_target"`` (or what the value
    estimator needs to write it: ``("next", "reward")``, ``("next", "done")``,
    ``("next", "terminated")``, the critic's inputs and theirs under ``"next"``). Input of
    :meth:`policy_step`: the actor's inputs, ``"action"`` and ``"advantage"`` (or what the
    estimator needs).

    Output of :meth:`forward`: ``"loss_critic"``. Output of :meth:`policy_step` (detached,
    batch size ``[]``): ``"accepted"`` (bool), ``"kl"`` (mean KL from the old policy after
    the step; 0 when rejected), ``"surrogate_improvement"`` (:math:`L(\theta) - L(\theta_{old})`
    of the kept step; 0 when rejected), ``"expected_improvement"`` (:math:`g^\top\Delta\theta`,
    the linear model's gain of the full step), ``"step_fraction"`` (:math:`\beta^k` kept, 0
    when rejected), ``"line_search_steps"`` (candidates evaluated; 0 when no step was tried,
    for a zero or non-finite gradient), ``"grad_norm"`` (:math:`\lVert g \rVert`) and, with an
    analytic entropy, ``"entropy"`` (the mean entropy before the step).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor, ValueOperator
        >>> from torch.distributions import Categorical
        >>> _ = torch.manual_seed(0)
        >>> logits = TensorDictModule(torch.nn.Linear(3, 4), ["observation"], ["logits"])
        >>> actor = ProbabilisticActor(logits, ["logits"], distribution_class=Categorical)
        >>> critic = ValueOperator(torch.nn.Linear(3, 1), in_keys=["observation"])
        >>> loss = TRPOLoss(actor, critic, max_kl=0.01)
        >>> batch = TensorDict({"observation": torch.randn(64, 3),
        ...                     "action": torch.randint(4, (64,)),
        ...                     "advantage": torch.randn(64, 1),
        ...                     "value_target": torch.randn(64, 1)}, [64])
        >>> info = loss.policy_step(batch)
        >>> bool(info["accepted"]), bool(info["kl"] <= 0.01)
        (True, True)
        >>> loss(batch)["loss_critic"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (see :meth:`set_keys`).

        Attributes:
            advantage: the advantage estimate. Default ``"advantage"``.
            value_target: the critic's regression target. Default ``"value_target"``.
            value: where the critic writes :math:`V(s)`. Default ``"state_value"``.
            action: the action taken. Default ``"action"``.
            reward: the reward, under ``"next"``. Default ``"reward"``.
            done: the done flag, under ``"next"``. Default ``"done"``.
            terminated: the termination flag, under ``"next"``. Default ``"terminated"``.
        """

        advantage: NestedKey = "advantage"
        value_target: NestedKey = "value_target"
        value: NestedKey = "state_value"
        action: NestedKey = "action"
        reward: NestedKey = "reward"
        done: NestedKey = "done"
        terminated: NestedKey = "terminated"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    default_value_estimator = ValueEstimators.GAE
    SUPPORTED_VALUE_ESTIMATORS = (
        ValueEstimators.TD0,
        ValueEstimators.TD1,
        ValueEstimators.TDLambda,
        ValueEstimators.GAE,
    )

    actor_network: ProbabilisticTensorDictSequential
    critic_network: TensorDictModule

    def __init__(
        self,
        actor_network: ProbabilisticTensorDictSequential,
        critic_network: TensorDictModule,
        *,
        max_kl: float = 0.01,
        cg_iters: int = 10,
        cg_damping: float = 0.1,
        line_search_steps: int = 10,
        backtrack_ratio: float = 0.5,
        kl_tolerance: float = 1.0,
        entropy_coeff: float = 0.0,
        normalize_advantage: bool = True,
        fisher_subsample: int = 1,
        reduction: str = "mean",
    ) -> None:
        super().__init__()
        if not max_kl > 0:
            raise ValueError(f"max_kl must be > 0, got {max_kl}")
        for name, value in (
            ("cg_iters", cg_iters),
            ("line_search_steps", line_search_steps),
            ("fisher_subsample", fisher_subsample),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}")
        if not cg_damping >= 0:
            raise ValueError(f"cg_damping must be >= 0, got {cg_damping}")
        if not 0 < backtrack_ratio < 1:
            raise ValueError(f"backtrack_ratio must lie in (0, 1), got {backtrack_ratio}")
        if not kl_tolerance > 0:
            raise ValueError(f"kl_tolerance must be > 0, got {kl_tolerance}")
        if not entropy_coeff >= 0:
            raise ValueError(f"entropy_coeff must be >= 0, got {entropy_coeff}")
        self.max_kl = float(max_kl)
        self.cg_iters = cg_iters
        self.cg_damping = float(cg_damping)
        self.line_search_steps = line_search_steps
        self.backtrack_ratio = float(backtrack_ratio)
        self.kl_tolerance = float(kl_tolerance)
        self.entropy_coeff = float(entropy_coeff)
        self.normalize_advantage = bool(normalize_advantage)
        self.fisher_subsample = fisher_subsample
        self.reduction = check_reduction(reduction)
        shared = {id(p) for p in actor_network.parameters()} & {
            id(p) for p in critic_network.parameters()
        }
        if shared:
            raise ValueError(
                f"{_NAME}: the actor and the critic share {len(shared)} parameter tensor(s); the "
                "policy step writes into the actor's parameters, so they must be separate"
            )
        self.actor_network = actor_network
        self.critic_network = critic_network
        self.actor_network_params = self.target_actor_network_params = None
        self.critic_network_params = self.target_critic_network_params = None

    # -- torchrl plumbing -------------------------------------------------------------------

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        if self._value_estimator is not None:
            self._value_estimator.set_keys(**self._estimator_keys())

    def _estimator_keys(self) -> dict[str, NestedKey]:
        keys = self.tensor_keys
        return {
            "advantage": keys.advantage,
            "value_target": keys.value_target,
            "value": keys.value,
            "reward": keys.reward,
            "done": keys.done,
            "terminated": keys.terminated,
        }

    def make_value_estimator(
        self, value_type: ValueEstimators | None = None, **hyperparams
    ) -> TRPOLoss:
        """Builds the estimator of advantages and value targets (GAE by default) over the
        critic; ``hyperparams`` (``gamma``, ``lmbda``, ``average_gae`` ...) go to it."""
        value_type, hp = self._prepare_value_estimator_kwargs(value_type, **hyperparams)
        if value_type is None:
            return self
        dispatch_value_estimator(
            self,
            value_type,
            supported=self.SUPPORTED_VALUE_ESTIMATORS,
            tensor_keys=self._estimator_keys(),
            **hp,
        )
        return self

    @property
    def in_keys(self) -> list[NestedKey]:
        """The inputs of :meth:`forward` when the value target is given."""
        return [*self.critic_network.in_keys, self.tensor_keys.value_target]

    @property
    def out_keys(self) -> list[str]:
        return ["loss_critic"]

    def _with_advantage(self, tensordict: TensorDictBase) -> TensorDictBase:
        if tensordict.get(self.tensor_keys.advantage, None) is None:
            tensordict = tensordict.clone(False)
            with torch.no_grad():
                self.value_estimator(tensordict)
        return tensordict

    # -- the critic ---------------------------------------------------------------------------

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        if tensordict.get(keys.value_target, None) is None:
            tensordict = self._with_advantage(tensordict)
        target = require(tensordict, keys.value_target, group_name="input", loss_name=_NAME)
        inputs = tensordict.select(*self.critic_network.in_keys, strict=False).copy()
        value = self.critic_network(inputs).get(keys.value)
        if value.shape != target.shape:
            raise ValueError(
                f"{_NAME}: the critic's {keys.value!r} has shape {tuple(value.shape)} and the "
                f"{keys.value_target!r} {tuple(target.shape)}; they must match"
            )
        error = (value - target.detach()).pow(2)
        if error.ndim > tensordict.batch_dims:
            error = error.flatten(tensordict.batch_dims).sum(-1)
        return TensorDict({"loss_critic": reduce(error, self.reduction)}, batch_size=[])

    # -- the policy ---------------------------------------------------------------------------

    def _policy_parameters(self) -> list[torch.nn.Parameter]:
        return [p for p in self.actor_network.parameters() if p.requires_grad]

    def _dist(self, observations: TensorDictBase) -> d.Distribution:
        return self.actor_network.get_dist(observations.copy())

    def policy_step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """One TRPO step of the actor's parameters, in place; returns the diagnostics.

        The old policy :math:`\\pi_{old}` is the actor as it is on entry (recomputed on the
        batch, as Baselines does, not read from stored log-probabilities).
        """
        keys = self.tensor_keys
        tensordict = self._with_advantage(tensordict).reshape(-1)
        params = self._policy_parameters()
        if not params:
            raise ValueError(f"{_NAME}: the actor has no trainable parameters")
        advantage = require(tensordict, keys.advantage, group_name="input", loss_name=_NAME)
        action = require(tensordict, keys.action, group_name="input", loss_name=_NAME)
        advantage = advantage.detach().reshape(tensordict.batch_size[0], -1)
        if advantage.shape[-1] != 1:
            raise ValueError(
                f"{_NAME}: {keys.advantage!r} must hold one value per sample, got shape "
                f"{tuple(advantage.shape)} for batch {tensordict.batch_size[0]}"
            )
        advantage = advantage.squeeze(-1)
        if self.normalize_advantage:
            std = advantage.std(correction=0) if advantage.numel() > 1 else advantage.new_ones(())
            advantage = (advantage - advantage.mean()) / std.clamp_min(1e-8)
        observations = tensordict.select(*self.actor_network.in_keys, strict=False)
        fisher_obs = observations[:: self.fisher_subsample]
        # The old policy from a copy of the parameters: a distribution whose parameters are
        # views of the actor's (an expanded mean) would follow the step otherwise.
        old_params = TensorDict.from_module(self.actor_network).detach().clone()
        with torch.no_grad(), old_params.to_module(self.actor_network):
            old_dist = self._dist(observations)
            old_log_prob = _per_sample(old_dist.log_prob(action), 1)
            old_entropy = _entropy(old_dist)
            fisher_old = self._dist(fisher_obs) if self.fisher_subsample > 1 else old_dist

        def surrogate(dist: d.Distribution) -> torch.Tensor:
            ratio = torch.exp(_per_sample(dist.log_prob(action), 1) - old_log_prob)
            gain = (ratio * advantage).mean()
            if self.entropy_coeff:
                entropy = _entropy(dist)
                if entropy is None:
                    raise ValueError(
                        f"{_NAME}: entropy_coeff > 0 needs a distribution with an analytic "
                        f"entropy; {type(dist).__name__} has none"
                    )
                gain = gain + self.entropy_coeff * entropy.mean()
            return gain

        def mean_kl(old: d.Distribution, new: d.Distribution) -> torch.Tensor:
            return _per_sample(d.kl_divergence(old, new), 1).mean()

        dist = self._dist(observations)
        surrogate_before = surrogate(dist)
        grads = _flat(torch.autograd.grad(surrogate_before, params, allow_unused=True), params)
        surrogate_before = surrogate_before.detach()
        device = grads.device
        out = {
            "accepted": torch.zeros((), dtype=torch.bool, device=device),
            "kl": torch.zeros((), device=device),
            "surrogate_improvement": torch.zeros((), device=device),
            "expected_improvement": torch.zeros((), device=device),
            "step_fraction": torch.zeros((), device=device),
            "line_search_steps": torch.zeros((), dtype=torch.long, device=device),
            "grad_norm": grads.norm().detach(),
        }
        if old_entropy is not None:
            out["entropy"] = old_entropy.mean()
        if not torch.isfinite(grads).all() or not grads.any():
            return TensorDict(out, batch_size=[])

        # Fisher-vector products: the Hessian of the mean KL at theta_old, by double backprop.
        kl_grads = _flat(
            torch.autograd.grad(
                mean_kl(fisher_old, self._dist(fisher_obs)),
                params,
                create_graph=True,
                allow_unused=True,
            ),
            params,
        )

        def fvp(vector: torch.Tensor) -> torch.Tensor:
            if not kl_grads.requires_grad:  # a KL independent of theta: a zero Fisher matrix
                return self.cg_damping * vector
            hv = torch.autograd.grad(kl_grads, params, vector, retain_graph=True, allow_unused=True)
            return _flat(hv, params).detach() + self.cg_damping * vector

        direction = conjugate_gradient(fvp, grads.detach(), iterations=self.cg_iters)
        curvature = direction.dot(fvp(direction))
        if not (torch.isfinite(curvature) and curvature > 0):
            return TensorDict(out, batch_size=[])
        full_step = direction * torch.sqrt(2 * self.max_kl / curvature)
        out["expected_improvement"] = grads.dot(full_step).detach()

        originals = [p.detach().clone() for p in params]
        start = torch.cat([p.reshape(-1) for p in originals])
        fraction = 1.0
        try:
            for trial in range(1, self.line_search_steps + 1):
                _assign(params, start + fraction * full_step)
                with torch.no_grad():
                    dist = self._dist(observations)
                    improvement = surrogate(dist) - surrogate_before
                    kl = mean_kl(old_dist, dist)
                out["line_search_steps"] = torch.tensor(trial, device=device)
                finite = torch.isfinite(improvement) and torch.isfinite(kl)
                if finite and kl <= self.kl_tolerance * self.max_kl and improvement > 0:
                    out.update(
                        accepted=torch.ones((), dtype=torch.bool, device=device),
                        kl=kl,
                        surrogate_improvement=improvement,
                        step_fraction=torch.tensor(fraction, device=device),
                    )
                    return TensorDict(out, batch_size=[])
                fraction *= self.backtrack_ratio
        except BaseException:
            _restore(params, originals)
            raise
        _restore(params, originals)
        return TensorDict(out, batch_size=[])


def _per_sample(values: torch.Tensor, batch_dims: int) -> torch.Tensor:
    """Sums a distribution's per-dimension terms (a non-``Independent`` Normal's ``[B, d]``)."""
    return values.flatten(batch_dims).sum(-1) if values.ndim > batch_dims else values


def _entropy(dist: d.Distribution) -> torch.Tensor | None:
    """The per-sample entropy, or ``None`` for a distribution with no closed form (a
    transformed one such as TanhNormal): the diagnostic is then left out."""
    base = dist
    while isinstance(base, d.Independent):
        base = base.base_dist
    if type(base).entropy is d.Distribution.entropy:
        return None
    return _per_sample(dist.entropy(), 1)


def _flat(grads: Sequence[torch.Tensor | None], params: Sequence[torch.Tensor]) -> torch.Tensor:
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for g, p in zip(grads, params, strict=True)
        ]
    )


def _restore(params: Sequence[torch.Tensor], originals: Sequence[torch.Tensor]) -> None:
    """Copies the saved tensors back: the parameters are their old selves bit for bit."""
    with torch.no_grad():
        for param, original in zip(params, originals, strict=True):
            param.copy_(original)


def _assign(params: Sequence[torch.Tensor], flat: torch.Tensor) -> None:
    with torch.no_grad():
        start = 0
        for param in params:
            size = param.numel()
            param.copy_(flat[start : start + size].view_as(param))
            start += size
