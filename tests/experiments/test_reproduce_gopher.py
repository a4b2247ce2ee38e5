"""End-to-end: ``hybrid-torchrl reproduce gopher --profile smoke``, the Apple game's report on
Atari Gopher, with the cpu profile's compact-state teacher."""

from __future__ import annotations

import csv
import json
import subprocess

import pytest

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.atari.frames import STATE_SIZE
from tests.conftest import gopher_smoke_command

STAGES = ("human", "teacher", "rl_expert", "il", "hybrid", "evaluate", "footage", "report")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_gopher_smoke_run_writes_the_report_then_skips_every_stage(gopher_smoke_run):
    run = gopher_smoke_run
    command = gopher_smoke_command(run)
    ledger = json.loads((run / "stages.json").read_text())
    assert tuple(ledger) == STAGES

    with (run / "results.csv").open() as file:
        rows = {row["agent"]: row for row in csv.DictReader(file)}
    assert set(rows) == {"human_proxy", "dqn", "il", "hybrid"}
    for row in rows.values():
        assert int(row["episodes"]) == 8
        assert float(row["min"]) <= float(row["average"]) <= float(row["max"])
    report = (run / "report.md").read_text()
    assert "human-proxy data (`human_proxy`), not human play" in report
    assert "| hybrid |" in report

    # The teacher learnt on the compact state and the students on frames: the RL-expert data
    # carries both, and the teacher's Q-values for distillation.
    teacher = json.loads((run / "teacher" / "config.json").read_text())
    assert teacher["obs_key"] == "state" and teacher["double_dqn"]
    rl = ExpertDataset.open(run / "data" / "rl_expert")
    human = ExpertDataset.open(run / "data" / "human_proxy")
    assert human.source == "human_proxy"
    assert rl.source == "rl_expert"
    assert rl.td["state"].shape[-1] == STATE_SIZE
    assert rl.td["observation"].shape[-3:] == (4, 84, 84)
    assert rl.td["teacher_action_value"].shape[-1] == 8
    # The teacher learnt on the game's rewards divided by 20; its recorded games keep the real
    # ones (20 a filled hole, 100 a bonked gopher, both in one step: 120). The toy teacher may
    # score nothing: tests/algorithms/test_dqn.py checks scaled rewards in its training loop.
    assert (teacher["reward_clip"], teacher["reward_scale"]) == (0.0, 0.05)
    for dataset in (rl, human):
        rewards = set(dataset.td["next", "reward"].unique().tolist())
        assert rewards <= {0.0, 20.0, 100.0, 120.0}, rewards
    assert max(human.td["next", "reward"].unique().tolist()) >= 20.0

    again = subprocess.run([*command, "--no-progress"], capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    for stage in STAGES:
        assert f"{stage}: already finished, skipped" in again.stdout
