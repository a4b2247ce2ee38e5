"""Atari Gopher (section IV-B) as a reproduction task."""

from __future__ import annotations

from functools import partial
from typing import Any

import torch

from hybrid_torchrl.envs.atari import GOPHER_ACTIONS, GOPHER_ENV_ID, make_gopher_env
from hybrid_torchrl.envs.atari.constants import NOOP
from hybrid_torchrl.envs.atari.proxy import GopherHumanProxy
from hybrid_torchrl.envs.atari.screen import make_gopher_screen_env
from hybrid_torchrl.evaluation.features import StateActionFeatures
from hybrid_torchrl.experiments.methods import DiscreteMethod
from hybrid_torchrl.experiments.reports import GameReport
from hybrid_torchrl.experiments.run import Task

N_ACTIONS = len(GOPHER_ACTIONS)
STEPS_PER_SECOND = 15
"""60 Hz emulator frames at frame skip 4."""


def _make_env(num_envs: int, seed: int, device: str, **options: Any):
    return make_gopher_env(num_envs, device=device, seed=seed, **options)


def _make_footage_env(num_envs: int, seed: int, device: str, **options: Any):
    return make_gopher_screen_env(num_envs, seed, device, **options)


def _proxy(seed: int) -> GopherHumanProxy:
    return GopherHumanProxy(seed=seed)


def gopher_task(config: Any) -> Task:
    """The Gopher task of ``config`` (a :class:`DiscreteRunConfig`); a bad game option fails
    here, at start."""
    if config.env.frame_size != 84:
        raise ValueError(
            f"env.frame_size must be 84 for Gopher (ale-py's resize), got {config.env.frame_size}"
        )
    if config.env.frame_padding != "same":
        raise ValueError(
            f"env.frame_padding must be 'same' for Gopher (ale-py stacks its frames), got "
            f"{config.env.frame_padding!r}"
        )
    options = {"frame_stack": config.env.frame_stack, **config.env.game}
    teacher_options = {**options, **config.env.teacher_game}
    for key, game_options in (("env.game", options), ("env.teacher_game", teacher_options)):
        try:
            make_gopher_env(1, **game_options).close()
        except TypeError as error:
            raise ValueError(f"{key}: {error}") from error
    return Task(
        name="gopher",
        env_id=GOPHER_ENV_ID,
        method=DiscreteMethod(n_actions=N_ACTIONS, rest_action=NOOP),
        report=GameReport(n_actions=N_ACTIONS),
        make_env=partial(_make_env, **options),
        make_teacher_env=partial(_make_env, **teacher_options),
        make_human_proxy=_proxy,
        judge_features=StateActionFeatures(N_ACTIONS),
        play_command="hybrid-torchrl play gopher --record PATH",
        # Hundreds of full-length episodes of 4x84x84 frames would not fit on disk: evaluation
        # keeps scores, actions and the compact state only.
        eval_exclude_keys=("collector", "observation", ("next", "observation")),
        rollout_metadata={"fps": STEPS_PER_SECOND},
        # A few episodes per agent keep the colour screen, as palette indices, for blind-test
        # clips: a third of the size of raw RGB.
        make_footage_env=partial(_make_footage_env, **options),
        footage_exclude_keys=(
            "collector",
            "observation",
            ("next", "observation"),
            ("next", "screen"),
            ("next", "screen_palette"),
        ),
        rest_action=torch.tensor(NOOP),
    )
