"""How a trained network acts when it plays: deterministically, or by sampling its action.

A policy here is a plain callable ``tensordict -> tensordict`` that writes ``"action"`` and runs
without gradients, for evaluation, recording and play. Training policies (exploration noise,
epsilon-greedy) are built by the trainers themselves.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import ExplorationType, set_exploration_type

__all__ = [
    "STUDENT_ACTIONS",
    "ConstantPolicy",
    "Policy",
    "UniformRandomPolicy",
    "deterministic_policy",
    "greedy_student",
    "sampling_policy",
    "sampling_student",
    "student_policy",
]

Policy = Callable[[TensorDictBase], TensorDictBase]
"""A policy as an env rollout calls it: reads the observation, writes ``"action"``."""

STUDENT_ACTIONS = ("greedy", "sample")
"""How a discrete student acts (:func:`student_policy`): the argmax of its logits, or a draw."""


def deterministic_policy(module: TensorDictModuleBase) -> Policy:
    """Runs ``module`` under ``ExplorationType.DETERMINISTIC``, without gradients.

    Exploration modules (epsilon-greedy, Ornstein-Uhlenbeck, Gaussian noise) step aside and a
    :class:`~torchrl.modules.ProbabilisticActor` returns its distribution's deterministic action:
    DQN's greedy action, DDPG's ``mu(s)``, ``tanh(loc)`` for GAIL's tanh-Gaussian and the
    mean clipped to the bounds for its plain Gaussian (a ``safe`` actor's projection).
    """

    def policy(tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            return module(tensordict)

    return policy


def sampling_policy(module: TensorDictModuleBase) -> Policy:
    """Runs ``module`` under ``ExplorationType.RANDOM``, without gradients: a
    :class:`~torchrl.modules.ProbabilisticActor` samples its action, as in training (GAIL's
    human-like variability). The draws come from torch's global generator."""

    def policy(tensordict: TensorDictBase) -> TensorDictBase:
        with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
            return module(tensordict)

    return policy


def greedy_student(student: TensorDictModuleBase) -> Policy:
    """The discrete student acting by the argmax of its ``"logits"``; puts it in eval mode
    (dropout off)."""
    student.eval()

    def policy(tensordict: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            logits = student(tensordict)["logits"]
        tensordict.set("action", logits.argmax(-1))
        return tensordict

    return policy


def sampling_student(student: TensorDictModuleBase, seed: int) -> Policy:
    """The discrete student acting by an action drawn from the softmax of its ``"logits"``; puts
    it in eval mode (dropout off).

    The draws come from a generator of its own seeded with ``seed``, so the same games give the
    same play whatever else uses torch's global generator.
    """
    student.eval()
    generator = torch.Generator().manual_seed(seed)

    def policy(tensordict: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            probabilities = student(tensordict)["logits"].softmax(-1).cpu()
        flat = probabilities.reshape(-1, probabilities.shape[-1])
        action = torch.multinomial(flat, 1, generator=generator).reshape(probabilities.shape[:-1])
        tensordict.set("action", action.to(tensordict.device or "cpu"))
        return tensordict

    return policy


def student_policy(student: TensorDictModuleBase, actions: str, *, seed: int) -> Policy:
    """:func:`greedy_student` (``actions="greedy"``) or :func:`sampling_student` (``"sample"``).

    Raises:
        ValueError: ``actions`` is not one of :data:`STUDENT_ACTIONS`.
    """
    if actions == "greedy":
        return greedy_student(student)
    if actions == "sample":
        return sampling_student(student, seed)
    raise ValueError(f"student actions must be one of {STUDENT_ACTIONS}, got {actions!r}")


class UniformRandomPolicy:
    """Uniformly random actions, seeded: a discrete action space's every action equally often, a
    bounded continuous one uniform over its box. A control agent of the human-likeness tests.

    Args:
        action_spec: the env's unbatched action spec (``Categorical``/``OneHot`` with ``n``,
            or ``Bounded``).
        seed: seed of the draws.
    """

    def __init__(self, action_spec: Any, seed: int) -> None:
        self.generator = torch.Generator().manual_seed(seed)
        space = action_spec.space
        self.n = getattr(space, "n", None)
        if self.n is None:
            self.low = space.low.float().cpu()
            self.high = space.high.float().cpu()
        self.one_hot = self.n is not None and tuple(action_spec.shape) == (self.n,)
        self.dtype = action_spec.dtype

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        if self.n is None:
            u = torch.rand((*batch, *self.low.shape), generator=self.generator)
            action = self.low + u * (self.high - self.low)
        else:
            action = torch.randint(self.n, batch, generator=self.generator)
            if self.one_hot:
                action = torch.nn.functional.one_hot(action, self.n)
        device = tensordict.device or "cpu"
        tensordict.set("action", action.to(device=device, dtype=self.dtype))
        return tensordict


class ConstantPolicy:
    """The same action at every step (a game's rest action: the control agent that never
    moves).

    Args:
        action: the action of one env, as the env's action spec holds it.
    """

    def __init__(self, action: torch.Tensor) -> None:
        self.action = torch.as_tensor(action)

    def __call__(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        action = self.action.expand(*batch, *self.action.shape).clone()
        tensordict.set("action", action.to(tensordict.device or "cpu"))
        return tensordict
