"""The two-sample test's controls on real rollouts of the Apple game and of Gopher's compact
state: held-out proxy play is indistinguishable from the proxy's recordings, the RL teacher,
a random agent and an always-resting one are told apart, and an agent that plays each episode as
the proxy with probability p scores higher as p grows."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.evaluation.human_likeness import HumanLikeness
from hybrid_torchrl.experiments.agents import agent_policies, control_policies
from hybrid_torchrl.experiments.chain import evaluate_agent, open_run
from hybrid_torchrl.experiments.config import load_config
from hybrid_torchrl.experiments.tasks import TASKS

EPISODES = 40
"""Rollouts per control agent: enough for the smallest mixture share to hold ten episodes."""


def _controls(env: str, run_dir: Path, tmp_path: Path) -> dict[str, list]:
    """Fresh rollouts of the smoke run's proxy and teacher, and of the two controls, each in a
    folder of its own, read as the report's test reads them."""
    config = load_config(env, "smoke", [f"evaluation.episodes={EPISODES}"])
    task = TASKS[env](config)
    # The smoke run's trained agents, in a run folder of their own for the new episode count.
    run = open_run(task, load_config(env, "smoke"), run_dir, progress=False)
    policies = {name: agent_policies(run)[name] for name in ("human_proxy", run.layout.teacher)}
    policies.update(control_policies(run))
    fresh = open_run(task, config, tmp_path / env, progress=False)
    rollouts = {}
    for name, policy in policies.items():
        path = fresh.layout.rollouts(name)
        rollouts[name] = evaluate_agent(fresh, name, policy, path)
    return rollouts


def _likeness(human: ExpertDataset, features) -> HumanLikeness:
    return HumanLikeness.prepare(
        human,
        features,
        human_label="human_proxy",
        window=16,
        holdout=0.5,
        folds=5,
        permutations=19,
        bootstrap=50,  # only the human row's interval is asserted: 50 resamples place it
        max_windows_per_episode=32,
        seed=0,
    )


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize(
    "env",
    # Each case asks for its own game's smoke run only, so that under pytest-xdist it joins
    # that run's worker (tests/conftest.py) and the other game's run is not built for it.
    [
        pytest.param(env, marks=pytest.mark.xdist_group(f"{env}_smoke_run"))
        for env in ("apple", "gopher")
    ],
)
def test_controls_on_real_rollouts(env, request, tmp_path):
    run_dir = request.getfixturevalue(f"{env}_smoke_run")
    rollouts = _controls(env, run_dir, tmp_path)
    task = TASKS[env](load_config(env, "smoke"))
    features = task.judge_features
    teacher = task.method.teacher

    # The proxy's fresh games, split in two: one half held out, the other the reference.
    proxy = rollouts["human_proxy"]
    likeness = _likeness(proxy, features)
    assert likeness.uses_state  # the compact state, not actions alone
    human_row = likeness.human_row()
    low, high = human_row.identified_as_human_interval
    assert low <= 50.0 <= high, (env, human_row)

    for name in (teacher, "random", "rest"):
        result = likeness.agent(rollouts[name])
        assert result.identified_as_human_pct < 10.0, (env, name, result)

    # Episodes of the proxy (held out from the reference) and of the teacher, mixed per episode.
    proxy_episodes = likeness.held_out
    teacher_episodes = features.episodes(rollouts[teacher], use_state=True)
    count = min(len(proxy_episodes), len(teacher_episodes))  # no episode twice in a mixture
    generator = torch.Generator().manual_seed(1)
    figures = []
    for share in (0.0, 0.25, 0.5, 0.75, 1.0):
        picks = torch.rand(count, generator=generator) < share
        mixture = [
            proxy_episodes[i] if pick else teacher_episodes[i]
            for i, pick in enumerate(picks.tolist())
        ]
        figures.append(likeness.agent(mixture).identified_as_human_pct)
    print(
        f"{env}: human row {human_row.identified_as_human_pct:.1f} [{low:.1f}, {high:.1f}]; "
        f"mixtures p = 0, .25, .5, .75, 1: {[round(f, 1) for f in figures]}"
    )
    assert figures == sorted(figures), (env, figures)
    assert figures[0] < 10.0 and figures[-1] > 35.0, (env, figures)
