"""The real TORCS (section IV-C) as a reproduction task."""

from __future__ import annotations

from dataclasses import asdict, fields, replace
from functools import partial
from typing import Any

import torch
from torchrl.envs import EnvBase, SerialEnv

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.torcs import (
    ENV_ID,
    FEATURE_SLICES,
    DriverParams,
    RaceSpec,
    TorcsHumanProxy,
    make_torcs_env,
    require_torcs,
)
from hybrid_torchrl.envs.torcs.drivers import HUMAN_PROXY_PARAMS
from hybrid_torchrl.evaluation.driving import JUDGE_FEATURES
from hybrid_torchrl.evaluation.features import ObservationFeatures
from hybrid_torchrl.experiments.methods import ContinuousMethod
from hybrid_torchrl.experiments.reports import DrivingReport
from hybrid_torchrl.experiments.run import Task

_RACE_KEYS = ("track", "car", "obstacles", "obstacle_spacing", "obstacle_jitter")


def _one_env(device: str, seconds: float, options: dict[str, Any]) -> EnvBase:
    return make_torcs_env(device=device, max_episode_seconds=seconds, **options)


def _make_env(
    num_envs: int, seed: int, device: str, *, seconds: float, options: dict[str, Any]
) -> EnvBase:
    # Each copy runs its own TORCS process; one env needs no batching wrapper.
    one = partial(_one_env, device, seconds, options)
    env = one() if num_envs == 1 else SerialEnv(num_envs, one, device=device)
    env.set_seed(seed)
    return env


def _proxy(params: DriverParams, seed: int) -> TorcsHumanProxy:
    return TorcsHumanProxy(params, seed=seed)


def _check_human(options: dict[str, Any], action_repeat: int, dataset: ExpertDataset) -> None:
    recorded = dataset.user_metadata
    for key in _RACE_KEYS:
        if key in recorded and recorded[key] != options[key]:
            raise ValueError(
                f"--human {dataset.path} was recorded with {key}={recorded[key]!r}, but this "
                f"run drives env.{key}={options[key]!r}"
            )
    if action_repeat != 1:
        raise ValueError(
            f"--human recordings hold one simulator tick per step; this run has "
            f"env.action_repeat={action_repeat} (set env.action_repeat=1)"
        )


def torcs_task(config: Any) -> Task:
    """The TORCS task of ``config`` (a :class:`ContinuousRunConfig`); checks the race against
    the installation and the proxy's settings at once."""
    env = config.env
    RaceSpec(
        track=env.track,
        car=env.car,
        obstacles=env.obstacles,
        obstacle_spacing=env.obstacle_spacing,
        obstacle_jitter=env.obstacle_jitter,
        start_spread=env.teacher_start_spread,
    ).validate(require_torcs())
    known = {f.name for f in fields(HUMAN_PROXY_PARAMS)}
    unknown = sorted(set(config.human_proxy) - known)
    if unknown:
        raise ValueError(f"human_proxy: unknown keys {unknown}; expected some of {sorted(known)}")
    proxy_params = replace(HUMAN_PROXY_PARAMS, **config.human_proxy)
    options = {
        "track": env.track,
        "car": env.car,
        "obstacles": env.obstacles,
        "obstacle_spacing": env.obstacle_spacing,
        "obstacle_jitter": env.obstacle_jitter,
        "action_repeat": env.action_repeat,
        "offtrack_seconds": env.offtrack_seconds,
        "reverse_seconds": env.reverse_seconds,
        "stuck_seconds": env.stuck_seconds,
        "stuck_distance": env.stuck_distance,
    }
    return Task(
        name="torcs",
        env_id=ENV_ID,
        method=ContinuousMethod(),
        report=DrivingReport(),
        make_env=partial(_make_env, seconds=env.max_episode_seconds, options=options),
        make_eval_env=partial(
            _make_env, seconds=config.evaluation.max_episode_seconds, options=options
        ),
        # Only the teacher's training races start elsewhere; its validation races are eval ones.
        make_teacher_env=partial(
            _make_env,
            seconds=env.training_seconds,
            options={**options, "start_spread": env.teacher_start_spread},
        ),
        make_student_env=partial(_make_env, seconds=env.training_seconds, options=options),
        make_human_proxy=partial(_proxy, proxy_params),
        judge_features=ObservationFeatures(FEATURE_SLICES, JUDGE_FEATURES),
        play_command="hybrid-torchrl play torcs --record PATH",
        metadata={
            **{key: options[key] for key in _RACE_KEYS},
            "episode_seconds": env.max_episode_seconds,
            "action_repeat": env.action_repeat,
        },
        human_proxy_metadata={"human_proxy_params": asdict(proxy_params)},
        check_human=partial(_check_human, options, env.action_repeat),
        eval_exclude_keys=("collector", ("next", "observation")),
        # No steering, no throttle: the car stays on the grid until the stuck timer ends it.
        rest_action=torch.zeros(2),
    )
