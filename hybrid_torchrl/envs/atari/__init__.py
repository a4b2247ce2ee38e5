"""Atari Gopher: batched and single torchrl envs with DQN preprocessing, a human proxy, play.

ale-py is an optional dependency (the ``atari`` extra); it is imported only when an env is built.
"""

from __future__ import annotations

from hybrid_torchrl.envs.atari.constants import GOPHER_ACTIONS, GOPHER_ENV_ID
from hybrid_torchrl.envs.atari.env import make_gopher_env

__all__ = ["GOPHER_ACTIONS", "GOPHER_ENV_ID", "make_gopher_env"]
