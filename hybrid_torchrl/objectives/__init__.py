"""Hybrid RL + IL objectives, next to ``torchrl.objectives``."""

from __future__ import annotations

from hybrid_torchrl.objectives.distill_mix import DistillMixLoss
from hybrid_torchrl.objectives.mixed_gail import MixedGAILLoss
from hybrid_torchrl.objectives.reward import DiscriminatorReward
from hybrid_torchrl.objectives.trpo import TRPOLoss

__all__ = ["DiscriminatorReward", "DistillMixLoss", "MixedGAILLoss", "TRPOLoss"]
