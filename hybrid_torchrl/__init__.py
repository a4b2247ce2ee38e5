"""hybrid-torchrl: TorchRL components for human-like agents (Dossa et al., hybrid RL + IL)."""

from __future__ import annotations

__version__ = "0.1.0"

SOURCES = ("human", "human_proxy", "rl_expert")
"""Where a batch of expert data came from. Scripted stand-ins for people are ``human_proxy``."""
