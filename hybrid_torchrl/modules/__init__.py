"""Networks of the paper's agents."""

from __future__ import annotations

from hybrid_torchrl.modules.networks import MLP, DiscretePolicyNet, Discriminator, NatureCNN

__all__ = ["MLP", "DiscretePolicyNet", "Discriminator", "NatureCNN"]
