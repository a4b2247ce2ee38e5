"""Networks of the paper's agents."""

from __future__ import annotations

from hybrid_torchrl.modules.networks import (
    CNN_LAYOUTS,
    MLP,
    DiscretePolicyNet,
    Discriminator,
    NatureCNN,
)

__all__ = ["CNN_LAYOUTS", "MLP", "DiscretePolicyNet", "Discriminator", "NatureCNN"]
