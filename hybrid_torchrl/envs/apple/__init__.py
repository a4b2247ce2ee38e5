"""The Apple game of Dossa et al. (section IV-A): batched torchrl env, gymnasium env, policies."""

from __future__ import annotations

from hybrid_torchrl.envs.apple.env import AppleGameEnv, make_apple_env
from hybrid_torchrl.envs.apple.game import (
    ACTION_NAMES,
    ACTIONS,
    NUM_ACTIONS,
    REST,
    STATE_DIM,
    STATE_FEATURES,
    AppleGameConfig,
    GameState,
    action_index,
    decode_state,
    encode_state,
    render_frames,
    render_gray,
    render_rgb,
    reset_games,
    step_games,
)

__all__ = [
    "ACTIONS",
    "ACTION_NAMES",
    "NUM_ACTIONS",
    "REST",
    "STATE_DIM",
    "STATE_FEATURES",
    "AppleGameConfig",
    "AppleGameEnv",
    "GameState",
    "action_index",
    "decode_state",
    "encode_state",
    "make_apple_env",
    "render_frames",
    "render_gray",
    "render_rgb",
    "reset_games",
    "step_games",
]
