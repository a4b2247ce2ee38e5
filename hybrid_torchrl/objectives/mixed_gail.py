"""The hybrid loss for continuous actions: a GAIL discriminator whose expert side is an
alpha-mixture of RL-expert and human trajectories (Dossa et al., Eq. (1))."""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torch.compiler import is_compiling
from torchrl.objectives import LossModule

from hybrid_torchrl.objectives import functional as fn
from hybrid_torchrl.objectives.common import (
    cached_layout,
    calls_module_directly,
    check_alpha,
    check_reduction,
    drop_target_updater_check,
    join_keys,
    network_parameters,
    reduce,
    register_network,
    require,
    run_network,
    source_group,
    validating,
)

_NAME = "MixedGAILLoss"
_ROLES = ("policy", "rl_expert", "human")


@dataclass(frozen=True)
class _Plan:
    """What ``forward`` reads and writes, derived from the loss's settings by
    :func:`~hybrid_torchrl.objectives.common.cached_layout` (rebuilt when they change).

    ``sources``: ``(role, group key, weight)`` per source, in the order the pairs are laid out.
    ``entries``: the network's input keys, read from every group. ``direct``: whether the network
    is a plain :class:`~tensordict.nn.TensorDictModule` writing only the logits, which the loss
    then calls on the concatenated tensors themselves (see ``MixedGAILLoss._discriminate``).
    """

    sources: tuple[tuple[str, NestedKey, float], ...]
    entries: tuple[NestedKey, ...]
    logits_key: NestedKey
    direct: bool
    in_keys: tuple[tuple[str, ...], ...]
    out_keys: tuple[str, ...]


@dataclass
class _PairLayout:
    """Per-pair constants of one batch layout (its sources in order, with their sizes ``n_i``).

    ``sign`` and ``coef`` (``[B]``) turn Eq. (1) into ``sum(coef * softplus(sign * x))``.

    The diagnostics are sums over pairs of the per-pair statistics ``[x > 0, D, H(D)]``, laid
    end to end (``[3B]``, all of the logits' dtype): ``weight`` (``[2S + 2, 3B]``) and ``offset``
    give, in one product, each source's count of correct pairs (a policy pair is right when
    ``x <= 0``: ``n_i - sum(x > 0)``; an expert pair when ``x > 0``), each source's sum of D, the
    sum of the entropies over all pairs and, in the last row, the balanced accuracy
    ``sum_i balance_i acc_i`` written out over the pairs (``balance_i / n_i`` times source
    ``i``'s row; count 1). Dividing by ``counts`` gives exact per-source means (an accuracy of 1
    stays 1). ``keys`` names the rows' results in order. Small matrices, so one product costs
    less than the dozen small ops of per-source means, which dominate an update of a small
    discriminator on the CPU.
    """

    names: list[str]
    keys: tuple[str, ...]
    sign: torch.Tensor
    coef: torch.Tensor
    weight: torch.Tensor
    offset: torch.Tensor
    counts: torch.Tensor
    zero: torch.Tensor

    @classmethod
    def build(
        cls, names: list[str], sizes: list[int], alpha: float, reduction: str, like: torch.Tensor
    ) -> _PairLayout:
        # Static shapes and Python numbers only, so that torch.compile traces it as constants.
        weights = [{"policy": 1.0, "rl_expert": alpha, "human": 1 - alpha}[n] for n in names]
        to = {"device": like.device, "dtype": like.dtype}
        total, n_sources = sum(sizes), len(names)

        def per_pair(values: list[float]) -> torch.Tensor:
            return torch.cat(
                [torch.full((n,), v, **to) for n, v in zip(sizes, values, strict=True)]
            )

        if reduction == "mean":
            coef = [w / n for w, n in zip(weights, sizes, strict=True)]
        else:
            coef = weights
        sign = [1.0 if n == "policy" else -1.0 for n in names]
        offset = [
            float(n) if name == "policy" else 0.0 for name, n in zip(names, sizes, strict=True)
        ]
        expert = [w if n != "policy" else 0.0 for n, w in zip(names, weights, strict=True)]
        # The balanced accuracy's weight on each source's accuracy; none without expert weight.
        balanced = sum(expert) > 0
        balance = [
            0.5 if n == "policy" else 0.5 * w / sum(expert) if balanced else 0.0
            for n, w in zip(names, expert, strict=True)
        ]
        # Rows: correct pairs per source, sum of D per source, sum of entropies over all pairs,
        # the balanced accuracy.
        weight = torch.zeros(2 * n_sources + 1 + balanced, 3 * total, **to)
        start = 0
        for i, size in enumerate(sizes):
            weight[i, start : start + size] = -sign[i]
            weight[n_sources + i, total + start : total + start + size] = 1.0
            start += size
        weight[2 * n_sources, 2 * total :] = 1.0
        counts = [*sizes, *sizes, total]
        keys = [
            *(f"disc_acc_{name}" for name in names),
            *(f"disc_mean_d_{name}" for name in names),
            "disc_entropy",
        ]
        if balanced:
            for i, size in enumerate(sizes):
                weight[-1] += (balance[i] / size) * weight[i]
            offset.append(sum(b * o / n for b, o, n in zip(balance, offset, sizes, strict=True)))
            counts.append(1)
            keys.append("disc_acc")
        return cls(
            names=names,
            keys=tuple(keys),
            sign=per_pair(sign),
            coef=per_pair(coef),
            weight=weight,
            offset=torch.tensor(
                [*offset[:n_sources], *([0.0] * (n_sources + 1)), *offset[n_sources:]], **to
            ),
            counts=torch.tensor(counts, **to),
            zero=torch.zeros((), **to),
        )


class MixedGAILLoss(LossModule):
    r"""The discriminator objective of the paper's Eq. (1), on raw logits.

    With :math:`x = f_w(s, a)` the discriminator's logit and :math:`D = \sigma(x)` the
    probability that a pair came from an expert, the discriminator minimises

    .. math::
        \mathcal{L}_D = \mathbb{E}_{\tau \sim \pi}\big[-\log(1 - D)\big]
            + \alpha\, \mathbb{E}_{\tau_{RL}}\big[-\log D\big]
            + (1 - \alpha)\, \mathbb{E}_{\tau_{HE}}\big[-\log D\big]
            - c_H\, \overline{H(D)}

    i.e. ``BCE(policy -> 0) + alpha * BCE(rl_expert -> 1) + (1 - alpha) * BCE(human -> 1)``, each
    expectation a mean over its own source's batch, minus ``entropy_coef`` times the mean
    Bernoulli entropy over all pairs (the authors' released code used ``1e-3``). This is Eq. (1)
    with the label convention of that code: expert-like pairs have positive logits. The policy
    then maximises the discriminator reward, see
    :class:`~hybrid_torchrl.objectives.DiscriminatorReward`.

    Args:
        discriminator_network: reads ``"observation"`` and ``"action"`` and writes raw logits
            at ``"d_logits"`` (``[B]`` or ``[B, 1]``; positive = expert-like; no sigmoid inside).

    Keyword Args:
        alpha: weight of the RL expert in the expert mixture, in ``[0, 1]``. Default 0.5, the
            paper's TORCS value. ``alpha = 0`` is plain GAIL on human data.
        entropy_coef: ``c_H >= 0``. Default 0.
        use_grad_penalty: add ``"loss_gp"``, a WGAN-GP penalty
            :math:`\lambda\, \mathbb{E}_{\hat x}[(\lVert\nabla_{\hat x} f_w(\hat x)\rVert_2 - 1)^2]`
            on :math:`\hat x = \epsilon\, x_{policy} + (1 - \epsilon)\, x_{expert}`, one
            :math:`\epsilon \sim U(0, 1)` per sample, where each policy pair is matched with an
            expert pair drawn from the alpha-mixture (so sources of any batch sizes work).
        gp_lambda: :math:`\lambda`. Default 10.
        reduction: ``"mean"`` (default); ``"sum"`` sums within each source before weighting;
            ``"none"`` returns the weighted per-pair terms concatenated in the order policy,
            rl_expert, human (their sum equals the ``"sum"`` reduction).
        functional: functionalise the discriminator (its parameters then live in
            ``discriminator_network_params`` and are swapped into the network on each call), as
            torchrl's losses do by default. Default ``False``: the discriminator stays a plain
            submodule, like ``PPOLoss(functional=False)``. This loss has no target network, so
            functionalising buys only ``vmap`` over parameter sets, while the swap costs a
            tenth of an update of a TORCS-sized discriminator on the CPU (see
            ``benchmarks/bench_losses.py``); a plain submodule also suits DDP and FSDP. A state
            dict saved in either layout loads into the other.
        validate: check the input's groups, keys and the logits' shape on each call (Python
            branches, cheap). Always skipped while :func:`torch.compile` traces the loss, so a
            compiled ``forward`` is one graph. Default ``True``.

    Input: a TensorDict of batch size ``[]`` with sub-TensorDicts ``"policy"``, ``"rl_expert"``
    and ``"human"``, each holding ``"observation"`` and ``"action"`` with its own batch size
    (a source whose weight is 0 may be absent; ``"policy"`` is always needed).
    As for any torchrl loss (:func:`~tensordict.nn.dispatch`), the input can also be given as
    keyword tensors named by the nested keys joined with ``"_"``: ``policy_observation``,
    ``policy_action``, ``rl_expert_observation``, ``rl_expert_action``, ``human_observation``,
    ``human_action`` (those of :attr:`in_keys`); the call then returns the tensors of
    :attr:`out_keys` as a tuple, in that order.

    Output: ``"loss_discriminator"`` (and ``"loss_gp"``), plus detached diagnostics:
    ``"disc_acc_policy"`` (fraction of policy logits ``<= 0``), ``"disc_acc_rl_expert"`` and
    ``"disc_acc_human"`` (fraction of logits ``> 0``), ``"disc_acc"`` (balanced:
    ``(acc_policy + acc_expert) / 2`` with ``acc_expert`` the alpha-weighted expert accuracy),
    ``"disc_mean_d_<source>"`` (mean D per source) and ``"disc_entropy"`` (mean Bernoulli entropy).
    The diagnostics are named by the source's role, not by its key: after
    ``set_keys(human="human_proxy")`` the human pairs are read from ``"human_proxy"`` and their
    accuracy is still ``"disc_acc_human"``, as torchrl's ``loss_*`` keys do not follow
    :meth:`set_keys` either, so that hooks and dashboards keep their names.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> class Disc(torch.nn.Module):
        ...     def __init__(self):
        ...         super().__init__()
        ...         self.net = torch.nn.Linear(5, 1)
        ...     def forward(self, obs, act):
        ...         return self.net(torch.cat([obs, act], -1))
        >>> disc = TensorDictModule(Disc(), ["observation", "action"], ["d_logits"])
        >>> loss = MixedGAILLoss(disc, alpha=0.5)
        >>> pairs = lambda n: TensorDict(
        ...     {"observation": torch.randn(n, 3), "action": torch.randn(n, 2)}, [n])
        >>> out = loss(TensorDict(
        ...     {"policy": pairs(64), "rl_expert": pairs(32), "human": pairs(16)}, []))
        >>> out["loss_discriminator"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Configurable keys (see :meth:`set_keys`).

        Attributes:
            policy: the group of the student policy's pairs. Default ``"policy"``.
            rl_expert: the group of RL-expert pairs. Default ``"rl_expert"``.
            human: the group of human pairs. Default ``"human"``.
            observation: the observation inside each group. Default ``"observation"``.
            action: the action inside each group. Default ``"action"``.
            d_logits: where the discriminator writes its logits. Default ``"d_logits"``.
        """

        policy: NestedKey = "policy"
        rl_expert: NestedKey = "rl_expert"
        human: NestedKey = "human"
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        d_logits: NestedKey = "d_logits"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys

    discriminator_network: TensorDictModule
    discriminator_network_params: TensorDictParams
    target_discriminator_network_params: TensorDictParams

    def __init__(
        self,
        discriminator_network: TensorDictModule,
        *,
        alpha: float = 0.5,
        entropy_coef: float = 0.0,
        use_grad_penalty: bool = False,
        gp_lambda: float = 10.0,
        reduction: str = "mean",
        functional: bool = False,
        validate: bool = True,
    ) -> None:
        super().__init__()
        self.alpha = check_alpha(alpha)
        self.validate = bool(validate)
        if entropy_coef < 0:
            raise ValueError(f"entropy_coef must be >= 0, got {entropy_coef}")
        if gp_lambda < 0:
            raise ValueError(f"gp_lambda must be >= 0, got {gp_lambda}")
        self.entropy_coef = float(entropy_coef)
        self.use_grad_penalty = bool(use_grad_penalty)
        self.gp_lambda = float(gp_lambda)
        self.reduction = check_reduction(reduction)
        register_network(
            self, discriminator_network, "discriminator_network", functional=functional
        )
        self._layouts: dict[tuple, _PairLayout] = {}
        drop_target_updater_check(self)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _current_plan(self) -> _Plan:
        keys = self.tensor_keys
        network = self.discriminator_network
        state = (
            keys.policy,
            keys.rl_expert,
            keys.human,
            keys.observation,
            keys.action,
            keys.d_logits,
            tuple(network.in_keys),
            tuple(network.out_keys_source),
            self.alpha,
            self.use_grad_penalty,
        )
        return cached_layout(self, state, self._build_plan)

    def _build_plan(self) -> _Plan:
        keys = self.tensor_keys
        network = self.discriminator_network
        weights = {"policy": 1.0, "rl_expert": self.alpha, "human": 1 - self.alpha}
        # The sources a keyword call passes: a weight-0 source is left out (a TensorDict input
        # may still hold it, and then its pairs and diagnostics are computed all the same).
        used = [role for role in _ROLES if weights[role] > 0 or role == "policy"]
        pair = (keys.observation, keys.action)
        out_keys = ["loss_discriminator", *(["loss_gp"] if self.use_grad_penalty else [])]
        return _Plan(
            sources=tuple((role, getattr(keys, role), weights[role]) for role in _ROLES),
            entries=tuple(network.in_keys),
            logits_key=keys.d_logits,
            direct=calls_module_directly(network, keys.d_logits),
            in_keys=tuple(join_keys(getattr(keys, role), key) for role in used for key in pair),
            out_keys=(
                *out_keys,
                "disc_acc",
                *(f"disc_acc_{role}" for role in used),
                *(f"disc_mean_d_{role}" for role in used),
                "disc_entropy",
            ),
        )

    @property
    def in_keys(self) -> list[tuple[str, ...]]:
        return list(self._current_plan().in_keys)

    @property
    def out_keys(self) -> list[str]:
        """The output keys for an input holding the groups of :attr:`in_keys`."""
        return list(self._current_plan().out_keys)

    def discriminator_logits(self, pairs: TensorDictBase) -> torch.Tensor:
        """Runs the discriminator on a batch of pairs and returns logits of shape ``[B]``."""
        return self._logits(pairs.select(*self.discriminator_network.in_keys, strict=False))

    def _logits(self, pairs: TensorDictBase, validate: bool = True) -> torch.Tensor:
        key = self.tensor_keys.d_logits
        with network_parameters(self, "discriminator_network"):
            out = self.discriminator_network(pairs)
        if validate:
            logits = require(out, key, group_name="discriminator output", loss_name=_NAME)
        else:
            logits = out.get(key)
        return self._checked_logits(logits, pairs.batch_size[0], validate)

    def _checked_logits(self, logits: torch.Tensor, batch: int, validate: bool) -> torch.Tensor:
        if validate:
            if not isinstance(logits, torch.Tensor):
                raise ValueError(
                    f"{_NAME}: the discriminator's {self.tensor_keys.d_logits!r} must be a "
                    f"tensor, got {type(logits).__name__}"
                )
            if logits.shape not in ((batch,), (batch, 1)):
                raise ValueError(
                    f"{_NAME}: {self.tensor_keys.d_logits!r} must have shape [B] or [B, 1] with "
                    f"B={batch}, got {tuple(logits.shape)}"
                )
        return logits.reshape(batch)

    def _discriminate(
        self, plan: _Plan, tensors: list[torch.Tensor], batch: int, validate: bool
    ) -> torch.Tensor:
        """The discriminator's logits ``[B]`` on the concatenated input tensors (called directly
        where it is a plain TensorDictModule: see :func:`~hybrid_torchrl.objectives.common.run_network`).
        """
        with network_parameters(self, "discriminator_network"):
            logits = run_network(
                self.discriminator_network,
                plan.entries,
                tensors,
                batch,
                plan.logits_key,
                direct=plan.direct,
                validate=validate,
                output_name="discriminator output",
                loss_name=_NAME,
            )
        return self._checked_logits(logits, batch, validate)

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        plan = self._current_plan()
        validate = validating(self)
        groups: dict[str, tuple[TensorDictBase, float]] = {}
        names, sizes = [], []
        columns: list[list[torch.Tensor]] = [[] for _ in plan.entries]
        for role, key, weight in plan.sources:
            group = source_group(tensordict, key, weight=weight, loss_name=_NAME, validate=validate)
            if group is None:
                continue
            for column, entry in zip(columns, plan.entries, strict=True):
                column.append(
                    require(group, entry, group_name=key, loss_name=_NAME)
                    if validate
                    else group.get(entry)
                )
            groups[role] = (group, weight)
            names.append(role)
            sizes.append(group.batch_size[0])
        # One discriminator pass over every pair keeps batch-norm statistics and speed sane.
        tensors = [column[0] if len(column) == 1 else torch.cat(column) for column in columns]
        logits = self._discriminate(plan, tensors, sum(sizes), validate)

        # Eq. (1) as one weighted sum over all pairs: BCE(x, 0) = softplus(x) for policy pairs,
        # BCE(x, 1) = softplus(-x) for expert pairs, each pair weighted by its source's weight
        # (over the source's size for the mean). Shapes: logits, sign, coef [B_pi + B_rl + B_h].
        layout = self._layout(names, sizes, logits)
        bce = F.softplus(layout.sign * logits)
        loss = layout.coef * bce if self.reduction == "none" else torch.dot(layout.coef, bce)
        if self.entropy_coef:
            entropy = fn.bernoulli_entropy(logits)
            loss = loss - self.entropy_coef * (
                entropy if self.reduction == "none" else reduce(entropy, self.reduction)
            )
        out = {"loss_discriminator": loss}
        if self.use_grad_penalty:
            out["loss_gp"] = self._gradient_penalty(groups)
        self._diagnostics(layout, logits.detach(), out)
        return TensorDict(out, batch_size=[])

    def _layout(self, names: list[str], sizes: list[int], like: torch.Tensor) -> _PairLayout:
        if is_compiling():
            # Traced once into the graph as constants; a cache would be a side effect to trace.
            return _PairLayout.build(names, sizes, self.alpha, self.reduction, like)
        # Batches of one run keep their sizes: the per-pair constants are built once per layout.
        key = (tuple(names), tuple(sizes), like.device, like.dtype, self.alpha, self.reduction)
        layout = self._layouts.get(key)
        if layout is None:
            if len(self._layouts) >= 8:
                self._layouts.clear()
            layout = self._layouts[key] = _PairLayout.build(
                names, sizes, self.alpha, self.reduction, like
            )
        return layout

    def _diagnostics(
        self, layout: _PairLayout, logits: torch.Tensor, out: dict[str, torch.Tensor]
    ) -> None:
        # Per pair: x > 0 (heaviside: as a float, since a boolean in the cat below costs a
        # conversion several times the other ops; x = 0 gives 0), D and the Bernoulli entropy
        # softplus(x) - x D (fn.bernoulli_entropy, reusing D); one product with the layout's
        # rows sums them per source and weighs the accuracies into the balanced one.
        d = torch.sigmoid(logits)
        entropy = torch.addcmul(F.softplus(logits), logits, d, value=-1)
        stats = torch.cat([torch.heaviside(logits, layout.zero), d, entropy])
        means = torch.addmv(layout.offset, layout.weight, stats) / layout.counts
        out.update(zip(layout.keys, means.unbind(), strict=True))

    def _gradient_penalty(self, groups: dict[str, tuple[TensorDictBase, float]]) -> torch.Tensor:
        keys = self.tensor_keys
        policy = groups["policy"][0]
        batch = policy.batch_size[0]
        experts = [(g, w) for name, (g, w) in groups.items() if name != "policy" and w > 0]
        # Expert pairs drawn from the alpha-mixture, one per policy pair: each source is chosen
        # with its weight, then a uniform pair within it.
        probs = torch.cat([torch.full((g.batch_size[0],), w / g.batch_size[0]) for g, w in experts])
        pair_keys = (keys.observation, keys.action)
        device = policy.get(keys.observation).device
        index = torch.multinomial(probs, batch, replacement=True).to(device)
        epsilon = torch.rand(batch, device=device)
        mixed = {}
        for key in pair_keys:
            p = policy.get(key).to(torch.get_default_dtype())
            e = torch.cat([g.get(key) for g, _ in experts])[index].to(p.dtype)
            eps = epsilon.reshape(batch, *([1] * (p.ndim - 1)))
            mixed[key] = (eps * p + (1 - eps) * e).requires_grad_(True)
        interpolates = TensorDict(mixed, batch_size=[batch])
        logits = self.discriminator_logits(interpolates)
        grads = torch.autograd.grad(
            logits.sum(), list(mixed.values()), create_graph=True, retain_graph=True
        )
        norms = torch.cat([g.reshape(batch, -1) for g in grads], -1).norm(2, dim=-1)
        return self.gp_lambda * reduce((norms - 1) ** 2, self.reduction)
