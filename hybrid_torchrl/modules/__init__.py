"""Networks of the paper's agents, their builders, and the policies that play them."""

from __future__ import annotations

from hybrid_torchrl.modules.builders import (
    make_ddpg_actor,
    make_ddpg_critic,
    make_discriminator,
    make_gail_policy,
    make_gail_value,
    make_q_network,
    make_student,
)
from hybrid_torchrl.modules.networks import (
    CNN_LAYOUTS,
    STUDENT_HEADS,
    DiscretePolicyNet,
    Discriminator,
    FactoredPolicyNet,
    NatureCNN,
    ObservationNormalizer,
)
from hybrid_torchrl.modules.policies import (
    STUDENT_ACTIONS,
    ConstantPolicy,
    Policy,
    UniformRandomPolicy,
    deterministic_policy,
    greedy_student,
    sampling_policy,
    sampling_student,
    student_policy,
)
from hybrid_torchrl.modules.sampler import GaussianSampler

__all__ = [
    "CNN_LAYOUTS",
    "STUDENT_ACTIONS",
    "STUDENT_HEADS",
    "ConstantPolicy",
    "DiscretePolicyNet",
    "Discriminator",
    "FactoredPolicyNet",
    "NatureCNN",
    "ObservationNormalizer",
    "Policy",
    "GaussianSampler",
    "UniformRandomPolicy",
    "deterministic_policy",
    "greedy_student",
    "make_ddpg_actor",
    "make_ddpg_critic",
    "make_discriminator",
    "make_gail_policy",
    "make_gail_value",
    "make_q_network",
    "make_student",
    "sampling_policy",
    "sampling_student",
    "student_policy",
]
