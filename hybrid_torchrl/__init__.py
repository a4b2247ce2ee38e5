"""hybrid-torchrl: TorchRL components for human-like agents (Dossa et al., hybrid RL + IL)."""

from __future__ import annotations

__version__ = "0.1.0"

SOURCES = ("human", "human_proxy", "rl_expert", "agent")
"""Where recorded play came from: a person (``human``), a scripted stand-in for one
(``human_proxy``), an RL expert (``rl_expert``), or any other agent under evaluation (``agent``)."""
