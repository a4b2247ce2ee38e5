"""The hybrid loss for continuous actions: a GAIL discriminator whose expert side is an
alpha-mixture of RL-expert and human trajectories (Dossa et al., Eq. (1))."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from hybrid_torchrl.objectives import functional as fn
from hybrid_torchrl.objectives.common import (
    check_alpha,
    check_reduction,
    join_keys,
    reduce,
    require,
    source_group,
)

_NAME = "MixedGAILLoss"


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

    Input: a TensorDict of batch size ``[]`` with sub-TensorDicts ``"policy"``, ``"rl_expert"``
    and ``"human"``, each holding ``"observation"`` and ``"action"`` with its own batch size
    (a source whose weight is 0 may be absent; ``"policy"`` is always needed).

    Output: ``"loss_discriminator"`` (and ``"loss_gp"``), plus detached diagnostics:
    ``"disc_acc_policy"`` (fraction of policy logits ``<= 0``), ``"disc_acc_rl_expert"`` and
    ``"disc_acc_human"`` (fraction of logits ``> 0``), ``"disc_acc"`` (balanced:
    ``(acc_policy + acc_expert) / 2`` with ``acc_expert`` the alpha-weighted expert accuracy),
    ``"disc_mean_d_<source>"`` (mean D per source) and ``"disc_entropy"`` (mean Bernoulli entropy).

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
    ) -> None:
        super().__init__()
        self.alpha = check_alpha(alpha)
        if entropy_coef < 0:
            raise ValueError(f"entropy_coef must be >= 0, got {entropy_coef}")
        if gp_lambda < 0:
            raise ValueError(f"gp_lambda must be >= 0, got {gp_lambda}")
        self.entropy_coef = float(entropy_coef)
        self.use_grad_penalty = bool(use_grad_penalty)
        self.gp_lambda = float(gp_lambda)
        self.reduction = check_reduction(reduction)
        self.convert_to_functional(discriminator_network, "discriminator_network")

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def in_keys(self) -> list[tuple[str, ...]]:
        keys = self.tensor_keys
        pair = (keys.observation, keys.action)
        groups = [keys.policy]
        if self.alpha > 0:
            groups.append(keys.rl_expert)
        if self.alpha < 1:
            groups.append(keys.human)
        return [join_keys(group, key) for group in groups for key in pair]

    @property
    def out_keys(self) -> list[str]:
        keys = ["loss_discriminator"]
        if self.use_grad_penalty:
            keys.append("loss_gp")
        return [
            *keys,
            "disc_acc",
            "disc_acc_policy",
            "disc_acc_rl_expert",
            "disc_acc_human",
            "disc_mean_d_policy",
            "disc_mean_d_rl_expert",
            "disc_mean_d_human",
            "disc_entropy",
        ]

    def discriminator_logits(self, pairs: TensorDictBase) -> torch.Tensor:
        """Runs the discriminator on a batch of pairs and returns logits of shape ``[B]``."""
        keys = self.tensor_keys
        with self.discriminator_network_params.to_module(self.discriminator_network):
            out = self.discriminator_network(
                pairs.select(*self.discriminator_network.in_keys, strict=False)
            )
        logits = require(out, keys.d_logits, group_name="discriminator output", loss_name=_NAME)
        batch = pairs.batch_size[0]
        if logits.shape not in ((batch,), (batch, 1)):
            raise ValueError(
                f"{_NAME}: {keys.d_logits!r} must have shape [B] or [B, 1] with B={batch}, "
                f"got {tuple(logits.shape)}"
            )
        return logits.reshape(batch)

    def _groups(self, tensordict: TensorDictBase) -> dict[str, tuple[TensorDictBase, float]]:
        keys = self.tensor_keys
        weights = {"policy": 1.0, "rl_expert": self.alpha, "human": 1 - self.alpha}
        groups = {}
        for name, weight in weights.items():
            key = getattr(keys, name)
            group = source_group(tensordict, key, weight=weight, loss_name=_NAME)
            if group is None:
                continue
            for entry in (keys.observation, keys.action):
                require(group, entry, group_name=key, loss_name=_NAME)
            groups[name] = (group, weight)
        return groups

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        groups = self._groups(tensordict)
        names = list(groups)
        sizes = [groups[name][0].batch_size[0] for name in names]
        # One discriminator pass over every pair keeps batch-norm statistics and speed sane.
        pairs = torch.cat(
            [groups[name][0].select(*self.discriminator_network.in_keys) for name in names], 0
        )
        logits = dict(zip(names, self.discriminator_logits(pairs).split(sizes), strict=True))

        terms = []
        for name in names:
            label = 0.0 if name == "policy" else 1.0
            bce = fn.bce_with_logits(logits[name], label)
            terms.append(groups[name][1] * reduce(bce, self.reduction))
        loss = torch.cat(terms) if self.reduction == "none" else torch.stack(terms).sum()

        all_logits = torch.cat(list(logits.values()))
        # Without an entropy bonus the entropy is a diagnostic only: no graph for it.
        entropy = fn.bernoulli_entropy(all_logits if self.entropy_coef else all_logits.detach())
        if self.entropy_coef:
            loss = loss - self.entropy_coef * (
                entropy if self.reduction == "none" else reduce(entropy, self.reduction)
            )
        out = {"loss_discriminator": loss}
        if self.use_grad_penalty:
            out["loss_gp"] = self._gradient_penalty(groups)
        out.update(self._diagnostics(logits, entropy))
        return TensorDict(out, batch_size=[])

    def _diagnostics(
        self, logits: dict[str, torch.Tensor], entropy: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        logits = {name: value.detach() for name, value in logits.items()}
        out = {}
        for name, value in logits.items():
            expert_like = value > 0
            out[f"disc_acc_{name}"] = (
                (~expert_like if name == "policy" else expert_like).float().mean()
            )
            out[f"disc_mean_d_{name}"] = torch.sigmoid(value).mean()
        expert_weights = {
            name: weight
            for name, weight in (("rl_expert", self.alpha), ("human", 1 - self.alpha))
            if name in logits and weight > 0
        }
        if expert_weights:
            total = sum(expert_weights.values())
            acc_expert = sum(out[f"disc_acc_{n}"] * w for n, w in expert_weights.items()) / total
            out["disc_acc"] = 0.5 * (out["disc_acc_policy"] + acc_expert)
        out["disc_entropy"] = entropy.detach().mean()
        return out

    def _gradient_penalty(self, groups: dict[str, tuple[TensorDictBase, float]]) -> torch.Tensor:
        keys = self.tensor_keys
        policy = groups["policy"][0]
        batch = policy.batch_size[0]
        experts = [(g, w) for name, (g, w) in groups.items() if name != "policy" and w > 0]
        # Expert pairs drawn from the alpha-mixture, one per policy pair: each source is chosen
        # with its weight, then a uniform pair within it.
        pool = torch.cat([g.select(keys.observation, keys.action) for g, _ in experts], 0)
        probs = torch.cat([torch.full((g.batch_size[0],), w / g.batch_size[0]) for g, w in experts])
        expert = pool[torch.multinomial(probs, batch, replacement=True).to(pool.device)]

        mixed = {}
        device = policy.device or policy.get(keys.observation).device
        epsilon = torch.rand(batch, device=device)
        for key in (keys.observation, keys.action):
            p = policy.get(key).to(torch.get_default_dtype())
            e = expert.get(key).to(torch.get_default_dtype())
            eps = epsilon.reshape(batch, *([1] * (p.ndim - 1)))
            mixed[key] = (eps * p + (1 - eps) * e).requires_grad_(True)
        interpolates = TensorDict(mixed, batch_size=[batch])
        logits = self.discriminator_logits(interpolates)
        grads = torch.autograd.grad(
            logits.sum(), list(mixed.values()), create_graph=True, retain_graph=True
        )
        norms = torch.cat([g.reshape(batch, -1) for g in grads], -1).norm(2, dim=-1)
        return self.gp_lambda * reduce((norms - 1) ** 2, self.reduction)
