"""Driving figures of TORCS episodes on hand-made datasets (hybrid_torchrl.evaluation.driving)."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.torcs import ENV_ID, FEATURE_SLICES, OBSERVATION_DIM
from hybrid_torchrl.evaluation.driving import episode_stats, human_likeness


def torcs_episode(
    steps: int, *, info: bool = False, offtrack_at: tuple[int, ...] = ()
) -> TensorDict:
    """One episode of the TORCS keys: speed 36 km/h + step, reward 1 m per step."""
    obs = torch.zeros(steps + 1, OBSERVATION_DIM)
    obs[:, FEATURE_SLICES["speedX"].start] = (36.0 + torch.arange(steps + 1)) / 300.0
    for step in offtrack_at:
        obs[step + 1, FEATURE_SLICES["trackPos"].start] = 1.5
    done = torch.zeros(steps, 1, dtype=torch.bool)
    done[-1] = True
    td = TensorDict(
        {
            "observation": obs[:-1],
            "action": torch.linspace(-0.5, 0.5, steps).unsqueeze(-1).repeat(1, 2),
            "next": {
                "observation": obs[1:],
                "reward": torch.ones(steps, 1),
                "done": done,
                "terminated": torch.zeros(steps, 1, dtype=torch.bool),
                "truncated": done.clone(),
            },
        },
        batch_size=[steps],
    )
    if info:
        td["next", "distance_raced"] = torch.arange(1, steps + 1, dtype=torch.float64) * 2
        td["next", "laps"] = torch.zeros(steps, dtype=torch.float64)
        td["next", "speed"] = torch.full((steps,), 50.0, dtype=torch.float64)
        td["next", "collisions"] = torch.full((steps,), 3.0, dtype=torch.float64)
        td["next", "obstacle_collisions"] = torch.full((steps,), 2.0, dtype=torch.float64)
        td["next", "offtrack_events"] = torch.full((steps,), 1.0, dtype=torch.float64)
    return td


def test_episode_stats_from_info_entries_and_from_observations_only(tmp_path):
    with ExpertDataset.writer(tmp_path / "agent", source="agent", env_id=ENV_ID) as writer:
        writer.add_episode(torcs_episode(10, info=True))
    stats = episode_stats(ExpertDataset.open(tmp_path / "agent"))
    assert stats == [
        {
            "distance": 20.0,
            "laps": 0.0,
            "speed": 50.0,
            "collisions": 3.0,
            "obstacle_collisions": 2.0,
            "offtrack": 1.0,
        }
    ]
    # Rollouts recorded before the env counted obstacle collisions: that figure is empty.
    older = torcs_episode(10, info=True).exclude(("next", "obstacle_collisions"))
    with ExpertDataset.writer(tmp_path / "older", source="agent", env_id=ENV_ID) as writer:
        writer.add_episode(older)
    (stats,) = episode_stats(ExpertDataset.open(tmp_path / "older"))
    assert stats["obstacle_collisions"] is None and stats["collisions"] == 3.0
    # Recordings of `play torcs` hold observations and rewards only (no info entries).
    with ExpertDataset.writer(tmp_path / "observed", source="human_proxy", env_id=ENV_ID) as writer:
        writer.add_episode(torcs_episode(10, offtrack_at=(2, 3, 7)))
        writer.add_episode(torcs_episode(4))
    stats = episode_stats(ExpertDataset.open(tmp_path / "observed"))
    assert stats[0]["distance"] == 10.0 and stats[1]["distance"] == 4.0
    assert stats[0]["laps"] is None and stats[0]["collisions"] is None
    assert stats[0]["obstacle_collisions"] is None
    assert stats[0]["offtrack"] == 2.0  # steps 2-3 are one excursion, step 7 another
    # speeds of the next observations: 37 ... 46 km/h
    assert stats[0]["speed"] == pytest.approx(sum(range(37, 47)) / 10, rel=1e-5)


def test_human_likeness_against_a_direct_formula():
    torch.manual_seed(0)
    obs = torch.randn(50, 3)
    human = TensorDict({"observation": obs, "action": torch.rand(50, 2) * 2 - 1}, batch_size=[50])

    def actor(td):
        td["action"] = torch.tanh(td["observation"][:, :2])
        return td

    out = human_likeness(human, actor=actor)
    expected = (torch.tanh(obs[:, :2]) - human["action"]).pow(2).mean().item()
    assert out["action_mse"] == pytest.approx(expected) and out["action_loglik"] is None

    # Both of GAIL's policy forms, their means partly beyond the bounds
    def params(observation):
        return 3 * observation[:, :2], torch.full((observation.shape[0], 2), 0.5)

    loc = 3 * obs[:, :2]
    for distribution, deterministic, target in (
        (TanhNormal, torch.tanh(loc), torch.atanh(human["action"].clamp(-0.999, 0.999))),
        (IndependentNormal, loc.clamp(-1, 1), human["action"]),
    ):
        kwargs = {"low": -1.0, "high": 1.0} if distribution is TanhNormal else {}
        gaussian = ProbabilisticActor(
            TensorDictModule(params, ["observation"], ["loc", "scale"]),
            in_keys=["loc", "scale"],
            spec=Bounded(-1.0, 1.0, (2,)),
            distribution_class=distribution,
            distribution_kwargs=kwargs,
            return_log_prob=True,
            safe=distribution is IndependentNormal,
        )
        out = human_likeness(human, gaussian=gaussian)
        log_prob = -((target - loc) ** 2) / (2 * 0.25) - math.log(0.5) - 0.5 * math.log(2 * math.pi)
        mse = (deterministic - human["action"]).pow(2).mean().item()
        assert out["action_mse"] == pytest.approx(mse, rel=1e-6), distribution
        assert out["action_loglik"] == pytest.approx(log_prob.sum(-1).mean().item(), rel=1e-6)
    with pytest.raises(ValueError, match="exactly one"):
        human_likeness(human)
