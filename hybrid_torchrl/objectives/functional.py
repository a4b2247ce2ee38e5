"""Pure tensor maths behind the hybrid losses.

Every function here works on plain tensors, with the shapes in its docstring, so that the
:class:`~torch.nn.Module` losses read like the paper's equations and the maths can be tested
against hand-computed values on its own.

Sign convention (shared with the authors' released code): a discriminator *logit* is positive
for expert-like pairs and ``D = sigmoid(logit)`` is the probability that a pair came from an
expert.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

RewardKind = Literal["gail", "log_d", "logit"]
REWARD_KINDS: tuple[str, ...] = ("gail", "log_d", "logit")


def temperature_softmax(action_values: torch.Tensor, temperature: float) -> torch.Tensor:
    r"""The teacher's softened policy :math:`\pi^{(T)}_{RL}(a|s) = \mathrm{softmax}(Q(s, \cdot) / T)_a`.

    Args:
        action_values: Q-values, shape ``[B, n_actions]``.
        temperature: ``T > 0``; ``T -> 0`` gives the greedy (hard) policy.

    Returns:
        Probabilities of shape ``[B, n_actions]``.

    Examples:
        >>> q = torch.tensor([[1.0, 1.1, 0.0]])
        >>> temperature_softmax(q, 1.0)  # close Q-values give close probabilities
        tensor([[0.4044, 0.4469, 0.1488]])
        >>> temperature_softmax(q, 0.1)  # the paper's T: mostly the best action
        tensor([[2.6894e-01, 7.3105e-01, 1.2210e-05]])
    """
    if temperature <= 0:
        raise ValueError(f"temperature must be > 0, got {temperature}")
    return torch.softmax(action_values / temperature, dim=-1)


def soft_cross_entropy(logits: torch.Tensor, target_probs: torch.Tensor) -> torch.Tensor:
    r"""Per-state cross-entropy to soft labels, :math:`-\sum_a p(a|s) \log \pi(a|s)`.

    Args:
        logits: the student's action logits, shape ``[B, n_actions]``.
        target_probs: the target distribution, shape ``[B, n_actions]``, rows summing to 1.

    Returns:
        Shape ``[B]``.
    """
    return -(target_probs * torch.log_softmax(logits, dim=-1)).sum(-1)


def hard_cross_entropy(logits: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    r"""Per-state cross-entropy to hard labels, :math:`-\log \pi(a_{human}|s)`.

    Args:
        logits: the student's action logits, shape ``[B, n_actions]``.
        actions: integer action indices, shape ``[B]``.

    Returns:
        Shape ``[B]``.
    """
    return F.cross_entropy(logits, actions, reduction="none")


def categorical_entropy(logits: torch.Tensor) -> torch.Tensor:
    r""":math:`H(\pi(\cdot|s)) = -\sum_a \pi(a|s)\log\pi(a|s)`, shape ``[B, n] -> [B]``."""
    log_probs = torch.log_softmax(logits, dim=-1)
    return -(log_probs.exp() * log_probs).sum(-1)


def bernoulli_entropy(logits: torch.Tensor) -> torch.Tensor:
    r"""Entropy of :math:`\mathrm{Bernoulli}(D)`, :math:`D = \sigma(x)`, per pair (nats).

    :math:`H = D\,\mathrm{softplus}(-x) + (1 - D)\,\mathrm{softplus}(x)`; ``ln 2`` at ``x = 0``.
    """
    d = torch.sigmoid(logits)
    return d * F.softplus(-logits) + (1 - d) * F.softplus(logits)


def discriminator_reward(logits: torch.Tensor, kind: RewardKind = "gail") -> torch.Tensor:
    r"""Turns discriminator logits into the policy's reward, elementwise.

    .. math::
        r_{gail}  &= -\log(1 - D) = \mathrm{softplus}(x) \quad (> 0,\ \text{GAIL, Ho \& Ermon}) \\
        r_{log\_d} &= \log D = -\mathrm{softplus}(-x) \quad (< 0) \\
        r_{logit} &= \log D - \log(1 - D) = x \quad (\text{AIRL style})

    Args:
        logits: raw discriminator logits, any shape.
        kind: one of ``"gail"``, ``"log_d"``, ``"logit"``.

    Examples:
        >>> x = torch.tensor([-2.0, 0.0, 2.0])  # from policy-like to expert-like pairs
        >>> discriminator_reward(x, "gail")
        tensor([0.1269, 0.6931, 2.1269])
        >>> discriminator_reward(x, "log_d")
        tensor([-2.1269, -0.6931, -0.1269])
    """
    if kind == "gail":
        return F.softplus(logits)
    if kind == "log_d":
        return -F.softplus(-logits)
    if kind == "logit":
        return logits
    raise ValueError(f"reward kind must be one of {REWARD_KINDS}, got {kind!r}")
