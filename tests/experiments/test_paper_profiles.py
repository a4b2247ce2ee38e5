"""The ``paper`` profiles, composed as a GPU user runs them, on CPU for a few hundred real steps
per stage: only counts are overridden, so every shape, key and network of the paper's setting is
built and run."""

from __future__ import annotations

import csv
import json

import pytest

from hybrid_torchrl.cli import main
from hybrid_torchrl.data import ExpertDataset

# Counts only: frames, episodes, epochs, test sizes. Sizes of networks, frames, batches and
# every rate stay the paper's.
COUNTS = [
    "device=cpu",
    "threads=1",
    "dqn.total_frames=512",
    "dqn.learning_starts=256",
    "dqn.eps_frames=256",
    "dqn.buffer_size=1024",
    "dqn.checkpoint_every=256",
    "student.epochs=1",
    "evaluation.episodes=4",
    "evaluation.num_envs=4",
    "judge.epochs=2",
    "c2st.permutations=19",
    "c2st.bootstrap=20",
    "c2st.control_episodes=4",
]
ENV_COUNTS = {
    "apple": [
        "data.human_frames=1600",
        "data.rl_expert_frames=1600",
        "student.train_size=1400",
        "student.test_size=200",
        "evaluation.clip_episodes=1",
    ],
    # Footage (the colour screen, cut at 60 s) does not depend on the profile and the Gopher
    # smoke chain records it; here it would cost a minute of CI.
    "gopher": [
        "env.game.max_episode_steps=300",
        "data.human_frames=1200",
        "data.rl_expert_frames=1200",
        "data.record_envs=4",
        "student.train_size=1000",
        "student.test_size=200",
        "evaluation.clip_episodes=0",
    ],
}


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize("env", ["apple", "gopher"])
def test_paper_profile_runs_every_stage_on_cpu(tmp_path, env):
    run = tmp_path / "run"
    argv = ["reproduce", env, "--profile", "paper", "--run-dir", str(run), "--no-progress"]
    assert main([*argv, *COUNTS, *ENV_COUNTS[env]]) == 0

    ledger = json.loads((run / "stages.json").read_text())
    assert tuple(ledger) == (
        "human",
        "teacher",
        "rl_expert",
        "il",
        "hybrid",
        "evaluate",
        "footage",
        "report",
    )
    teacher = json.loads((run / "teacher" / "config.json").read_text())
    assert (teacher["obs_key"], teacher["cnn"], teacher["hidden"]) == (
        "observation",
        "nature",
        [512],
    )
    assert teacher["batch_size"] == 32 and teacher["update_every"] == 4
    student = json.loads((run / "students" / "hybrid" / "config.json").read_text())
    assert (student["cnn"], student["hidden"], student["batch_size"]) == ("nature", [512], 32)
    data = ExpertDataset.open(run / "data" / "rl_expert")
    assert tuple(data.td[:2]["observation"].shape) == (2, 4, 84, 84)
    with (run / "results.csv").open() as file:
        agents = [row["agent"] for row in csv.DictReader(file)]
    assert agents == ["human_proxy", "dqn", "il", "hybrid"]
    report = (run / "report.md").read_text()
    assert "profile `paper`" in report
    # The count overrides are the only departures set on the command line.
    assert report.count("set on the command line") >= 3
