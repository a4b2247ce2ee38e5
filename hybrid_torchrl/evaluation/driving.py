"""Driving figures and human-likeness of TORCS episodes (paper section IV-C).

* :func:`episode_stats`: distance raced, laps completed, mean speed (km/h), collisions (the env's
  counter of simulator ticks at which the car's damage rose: a car pushing against an obstacle
  counts every tick), obstacle collisions (those of them with a parked car within
  :data:`~hybrid_torchrl.envs.torcs.env.OBSTACLE_CONTACT_DISTANCE`, see
  :func:`~hybrid_torchrl.envs.torcs.env.is_obstacle_contact`) and off-track events (times the car
  left the track, ``|trackPos| > 1``), read from the env's per-step info entries; a person's
  recording (``play torcs --record``) has none, and its figures come from the rewards and the
  observation (laps and collisions empty; obstacle collisions also empty for rollouts recorded
  before the env counted them).
* :func:`human_likeness`: action MSE and Gaussian log-likelihood on held-out human(-proxy)
  states; :func:`driving_row` adds the 1-D Wasserstein distances of the per-step speed and
  steering to the human(-proxy) recordings and the judge's figure.
"""

from __future__ import annotations

import statistics
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.envs import ExplorationType, set_exploration_type

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.torcs.env import FEATURE_SLICES
from hybrid_torchrl.evaluation.metrics import (
    action_mse,
    distribution_distance,
    gaussian_log_likelihood,
)
from hybrid_torchrl.evaluation.run_judge import RunJudge
from hybrid_torchrl.modules.sampler import check_gaussian_actor

__all__ = [
    "COLUMNS",
    "JUDGE_FEATURES",
    "driving_row",
    "episode_stats",
    "human_likeness",
    "step_speeds",
]

COLUMNS = (
    "agent",
    "episodes",
    "distance_mean",
    "distance_std",
    "laps_mean",
    "speed_mean",
    "collisions_mean",
    "obstacle_collisions_mean",
    "offtrack_mean",
    "action_mse",
    "action_loglik",
    "speed_distance",
    "steer_distance",
    "judge_human_pct",
)

JUDGE_FEATURES = ("angle", "trackPos", "speedX", "speedY")
"""Observation features the judge reads at each step, with the action: heading, lateral
position, speed and lateral speed, how a driver holds the car on the road."""

_SPEED_X = FEATURE_SLICES["speedX"].start
_TRACK_POS = FEATURE_SLICES["trackPos"].start
_SPEED_SCALE = 300.0  # the observation's speeds are km/h / 300
_CLAMP = 1.0 - 1e-3


def _has(td: TensorDictBase, key: str | tuple[str, ...]) -> bool:
    return key in td.keys(include_nested=True)


def step_speeds(td: TensorDictBase) -> torch.Tensor:
    """Per-step speed along the car (km/h): the env's info entry, else the observation's."""
    if _has(td, ("next", "speed")):
        return td.get(("next", "speed")).reshape(-1).double()
    for key in (("next", "observation"), "observation"):
        if _has(td, key):
            return td.get(key)[..., _SPEED_X].reshape(-1).double() * _SPEED_SCALE
    raise ValueError(f"no ('next', 'speed') nor observation in {sorted(map(str, td.keys()))}")


def episode_stats(dataset: ExpertDataset) -> list[dict[str, float | None]]:
    """Distance, laps, mean speed, collisions (all and with obstacles) and off-track events of
    each episode.

    Args:
        dataset: rollouts or recordings through the TORCS env (info entries at
            ``("next", <name>)``), or a person's recording (observations only).

    Returns:
        One dict per episode; ``laps``, ``collisions`` and ``obstacle_collisions`` are ``None``
        without info entries.
    """
    td = dataset.td
    info = _has(td, ("next", "distance_raced"))
    stats = []
    for start, end in dataset.episodes:
        episode = td[start:end]
        last = end - start - 1
        if info:
            distance = float(episode.get(("next", "distance_raced"))[last])
            laps = float(episode.get(("next", "laps"))[last])
            collisions = float(episode.get(("next", "collisions"))[last])
            obstacle = (
                float(episode.get(("next", "obstacle_collisions"))[last])
                if _has(episode, ("next", "obstacle_collisions"))
                else None
            )
            offtrack = float(episode.get(("next", "offtrack_events"))[last])
        else:
            # The reward is the distance raced during the step.
            distance = float(episode.get(("next", "reward")).double().sum())
            laps = collisions = obstacle = None
            position = episode.get(("next", "observation"))[..., _TRACK_POS].abs() > 1.0
            entered = position[1:] & ~position[:-1]
            offtrack = float(int(position[0]) + int(entered.sum()))
        stats.append(
            {
                "distance": distance,
                "laps": laps,
                "speed": float(step_speeds(episode).mean()),
                "collisions": collisions,
                "obstacle_collisions": obstacle,
                "offtrack": offtrack,
            }
        )
    return stats


def _mean(values: list[float | None]) -> float | None:
    if any(v is None for v in values):
        return None
    return statistics.fmean(values)


# -- human-likeness -----------------------------------------------------------------------------


def human_likeness(
    human_test: TensorDictBase,
    *,
    actor: TensorDictModule | None = None,
    gaussian: TensorDictModule | None = None,
) -> dict[str, float | None]:
    """Action MSE and Gaussian log-likelihood of an agent on held-out human(-proxy) states.

    Args:
        human_test: held-out human(-proxy) transitions (``"observation"``, ``"action"``).
        actor: a deterministic policy writing ``"action"`` (DDPG): MSE only.
        gaussian: a Gaussian policy (GAIL, hybrid; as
            :func:`~hybrid_torchrl.modules.sampler.check_gaussian_actor` accepts) writing
            ``"loc"`` and ``"scale"``: MSE of its deterministic action (``tanh(loc)`` for a
            tanh-Gaussian, ``loc`` clipped to the bounds for a plain one) and the log-likelihood
            of the human's actions under ``Normal(loc, scale)``, of their ``atanh`` (clamped)
            for a tanh-Gaussian, which is where its Gaussian lives. The two forms' likelihoods
            are in different spaces: compare them between agents of one form.

    Returns:
        ``{"action_mse": ..., "action_loglik": ...}``; ``None`` where not defined.
    """
    if (actor is None) == (gaussian is None):
        raise ValueError("pass exactly one of actor (deterministic) and gaussian (stochastic)")
    human_actions = human_test.get("action").double()
    inputs = TensorDict({"observation": human_test.get("observation")}, batch_size=human_test.shape)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        if actor is not None:
            predicted = actor(inputs).get("action").double()
            return {"action_mse": action_mse(predicted, human_actions), "action_loglik": None}
        squash = check_gaussian_actor(gaussian, "human_likeness")
        out = gaussian(inputs)
    loc, scale = out.get("loc").double(), out.get("scale").double()
    target = torch.atanh(human_actions.clamp(-_CLAMP, _CLAMP)) if squash else human_actions
    return {
        "action_mse": action_mse(out.get("action").double(), human_actions),
        "action_loglik": gaussian_log_likelihood(loc, scale, target),
    }


def driving_row(
    agent: str,
    episodes: ExpertDataset,
    *,
    human: ExpertDataset,
    human_test: TensorDictBase,
    actor: TensorDictModule | None = None,
    gaussian: TensorDictModule | None = None,
    judge: RunJudge | None = None,
) -> dict[str, Any]:
    """One row of the table.

    Args:
        agent: the row's name.
        episodes: the agent's evaluation episodes (for a person's recording, the recording).
        human: the human(-proxy) recordings, the reference of the distribution distances.
        human_test: held-out human(-proxy) transitions for the action comparisons.
        actor: the agent as a deterministic policy (DDPG).
        gaussian: the agent as a Gaussian policy (GAIL, hybrid).
        judge: the run's secondary judge; ``None`` leaves ``judge_human_pct`` empty.
    """
    stats = episode_stats(episodes)
    if not stats:
        raise ValueError(f"agent {agent!r} has no evaluation episodes")
    distances = [s["distance"] for s in stats]
    row: dict[str, Any] = {
        "agent": agent,
        "episodes": len(stats),
        "distance_mean": statistics.fmean(distances),
        "distance_std": statistics.stdev(distances) if len(distances) > 1 else 0.0,
        "laps_mean": _mean([s["laps"] for s in stats]),
        "speed_mean": statistics.fmean(s["speed"] for s in stats),
        "collisions_mean": _mean([s["collisions"] for s in stats]),
        "obstacle_collisions_mean": _mean([s["obstacle_collisions"] for s in stats]),
        "offtrack_mean": statistics.fmean(s["offtrack"] for s in stats),
        "action_mse": None,
        "action_loglik": None,
        "speed_distance": None,
        "steer_distance": None,
    }
    if actor is not None or gaussian is not None:
        row.update(human_likeness(human_test, actor=actor, gaussian=gaussian))
    if Path(episodes.path).resolve() != Path(human.path).resolve():
        row["speed_distance"] = distribution_distance(
            step_speeds(episodes.td), step_speeds(human.td)
        )
        row["steer_distance"] = distribution_distance(
            episodes.td.get("action")[..., 0], human.td.get("action")[..., 0]
        )
    row["judge_human_pct"] = judge.identified_as_human_pct(episodes) if judge is not None else None
    return row
