"""The Apple game of section IV-A as a reproduction task."""

from __future__ import annotations

from functools import partial
from typing import Any

import torch
from torchrl.envs import EnvBase

from hybrid_torchrl.envs.apple import (
    ENV_ID,
    NUM_ACTIONS,
    REST,
    AppleGameConfig,
    AppleHumanProxy,
    make_apple_env,
)
from hybrid_torchrl.evaluation.features import StateActionFeatures
from hybrid_torchrl.experiments.methods import DiscreteMethod
from hybrid_torchrl.experiments.reports import GameReport
from hybrid_torchrl.experiments.run import Task


def _make_env(
    num_envs: int,
    seed: int,
    device: str,
    *,
    frame_stack: int,
    frame_size: int,
    game: AppleGameConfig,
    frame_padding: str = "same",
) -> EnvBase:
    return make_apple_env(
        num_envs,
        obs_type="pixels",
        frame_stack=frame_stack,
        frame_size=frame_size,
        frame_padding=frame_padding,
        config=game,
        device=device,
        seed=seed,
    )


def _proxy(game: AppleGameConfig, seed: int) -> AppleHumanProxy:
    return AppleHumanProxy(game, seed=seed)


def apple_task(config: Any) -> Task:
    """The Apple game task of ``config`` (a :class:`DiscreteRunConfig`); checks the game's
    options at once."""
    try:
        game = AppleGameConfig(**config.env.game)
        teacher_game = AppleGameConfig(**{**config.env.game, **config.env.teacher_game})
    except TypeError as error:
        raise ValueError(f"env.game or env.teacher_game: {error}") from error
    # Partials of module-level functions, not closures: multi-process collectors pickle them.
    make_env = partial(
        _make_env,
        frame_stack=config.env.frame_stack,
        frame_size=config.env.frame_size,
        frame_padding=config.env.frame_padding,
        game=game,
    )
    return Task(
        name="apple",
        env_id=ENV_ID,
        method=DiscreteMethod(n_actions=NUM_ACTIONS, rest_action=REST),
        report=GameReport(n_actions=NUM_ACTIONS),
        make_env=make_env,
        make_teacher_env=partial(make_env, game=teacher_game),
        make_human_proxy=partial(_proxy, game),
        judge_features=StateActionFeatures(NUM_ACTIONS),
        play_command="hybrid-torchrl play apple --record PATH",
        # Evaluation rollouts keep the compact state, not the frames: it is enough to render
        # and judge an episode, at a fraction of the size.
        eval_exclude_keys=("collector", "observation", ("next", "observation")),
        rollout_metadata={"fps": game.ticks_per_second},
        rest_action=torch.tensor(REST),
        score_note=(
            "the Apple game's rules (`AppleGameConfig`) were chosen so that greedy play takes "
            "about 37 apples an episode and the human proxy about half as many, as DQN (36.27) "
            "and the human (18.71) did in the paper's Table V: the ordering of the teacher and "
            "the proxy is built into the game, not an independent result"
        ),
    )
