"""End-to-end: ``hybrid-torchrl reproduce apple --profile smoke``, killed and resumed."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hybrid_torchrl.cli import main
from hybrid_torchrl.data import ExpertDataset

CLI = [sys.executable, "-m", "hybrid_torchrl.cli"]
STAGES = ("human", "teacher", "rl_expert", "il", "hybrid", "evaluate", "footage", "report")


def _ledger(run: Path) -> dict:
    try:
        return json.loads((run / "stages.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_smoke_run_killed_mid_training_resumes_to_the_full_table(tmp_path):
    run = tmp_path / "run"
    command = [
        *CLI,
        "reproduce",
        "apple",
        "--profile",
        "smoke",
        "--run-dir",
        str(run),
        "--no-progress",
    ]
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 600
    # Kill it once the teacher has written a checkpoint but before it finished training.
    while time.monotonic() < deadline and not (run / "teacher" / "checkpoint.pt").exists():
        assert process.poll() is None, "the run ended before it was killed"
        time.sleep(0.2)
    process.send_signal(signal.SIGKILL)
    process.wait()
    before = _ledger(run)
    assert "human" in before and "teacher" not in before
    human = ExpertDataset.open(run / "data" / "human_proxy")
    assert human.source == "human_proxy" and len(human) >= 1600

    result = subprocess.run(command, capture_output=True, text=True, timeout=800)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "human: already finished, skipped" in result.stdout
    after = _ledger(run)
    assert after["human"] == before["human"]  # not redone
    assert tuple(after) == STAGES

    with (run / "results.csv").open() as file:
        rows = {row["agent"]: row for row in csv.DictReader(file)}
    assert set(rows) == {"human_proxy", "dqn", "il", "hybrid"}
    for row in rows.values():
        assert int(row["episodes"]) == 20
        assert float(row["min"]) <= float(row["average"]) <= float(row["max"])
    for agent in ("dqn", "il", "hybrid"):
        assert 0.0 <= float(rows[agent]["human_agreement"]) <= 1.0
    report = (run / "report.md").read_text()
    assert "human-proxy data (`human_proxy`), not human play" in report
    assert "**Calibration:** the Apple game's rules" in report
    assert "| dqn > hybrid |" in report and "| human_proxy > il |" in report
    assert "- softened teacher (T 0.1) on the RL-expert states: mean entropy" in report
    departures = report.split("## Departures from the paper", 1)[1]
    assert "| Frame skip (Table I) | – | 4 | 1 | departs |" in departures
    assert "smoke: toy size, for tests only" in departures
    for chart in ("scores.png", "learning_curves.png"):
        assert (run / chart).stat().st_size > 1000
    rl = ExpertDataset.open(run / "data" / "rl_expert")
    assert rl.source == "rl_expert" and "teacher_action_value" in rl.td.keys()

    # A third run finds everything done and changes nothing.
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and _ledger(run) == after


@pytest.mark.parametrize(
    "env, override, message",
    [
        ("apple", "dqn.lr=-1", "dqn.lr must be > 0"),
        ("apple", "student.alpha=2", "student.alpha"),
        ("apple", "dqn.nope=1", "dqn.nope"),
        ("apple", "collector.num_workers=3", "collector.num_workers"),
        ("gopher", "+env.teacher_game.nope=1", "env.teacher_game"),
        ("gopher", "dqn.cnn=resnet", "dqn.cnn"),
        ("gopher", "evaluation.student_actions=softmax", "evaluation.student_actions"),
        ("apple", "env.frame_padding=edge", "env.frame_padding must be 'same' or 'zeros'"),
        ("gopher", "env.frame_padding=zeros", "env.frame_padding must be 'same' for Gopher"),
    ],
)
def test_bad_override_fails_at_start_naming_the_key(tmp_path, capsys, env, override, message):
    run = tmp_path / "r"
    assert main(["reproduce", env, "--profile", "smoke", "--run-dir", str(run), override]) == 2
    assert message in capsys.readouterr().err
    assert not (run / "stages.json").exists()


@pytest.mark.parametrize("profile", ["smoke", "cpu", "paper"])
def test_every_profile_loads(profile):
    from hybrid_torchrl.experiments.config import load_config

    config = load_config("apple", profile)
    assert config.profile == profile
    assert config.needs_gpu == (profile == "paper")
    if profile == "paper":  # Table I and section IV-A
        assert (config.dqn.lr, config.dqn.gamma, config.dqn.total_frames) == (1e-6, 0.9, 8_000_000)
        assert (config.student.alpha, config.student.temperature, config.student.lr) == (
            0.93,
            0.1,
            1e-4,
        )
        assert (config.student.train_size, config.student.test_size, config.env.frame_size) == (
            14_500,
            1_500,
            84,
        )
    os.environ.pop("HYDRA_FULL_ERROR", None)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_stages_at_once_give_the_sequential_chain_s_results_and_stop_at_a_failed_one(tmp_path):
    def reproduce(run: Path, *extra: str) -> subprocess.CompletedProcess:
        command = [*CLI, "reproduce", "apple", "--profile", "smoke", "--run-dir", str(run)]
        return subprocess.run(
            [*command, "--no-progress", *extra], capture_output=True, text=True, timeout=800
        )

    one_by_one, at_once = tmp_path / "one_by_one", tmp_path / "at_once"
    assert reproduce(one_by_one).returncode == 0
    result = reproduce(at_once, "parallel_stages=2")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "[apple] teacher ... (beside human)" in result.stdout
    assert "[apple] hybrid ... (beside il)" in result.stdout
    assert set(_ledger(at_once)) == set(STAGES)
    for file in ("teacher/teacher.pt", "students/il/student.pt", "students/hybrid/student.pt"):
        assert (one_by_one / file).read_bytes() == (at_once / file).read_bytes(), file
    assert (one_by_one / "results.csv").read_text() == (at_once / "results.csv").read_text()
    again = reproduce(at_once, "parallel_stages=2")
    assert again.returncode == 0 and again.stdout.count("already finished, skipped") == 8

    # A proxy recording passed as a person's: the human stage fails; the teacher, started
    # beside it, finishes and is kept; nothing after them starts.
    failing = tmp_path / "failing"
    proxy = one_by_one / "data" / "human_proxy"
    result = reproduce(failing, "--human", str(proxy), "parallel_stages=2")
    assert result.returncode == 2, result.stderr[-3000:]
    assert "stage(s) human failed, rl_expert, il, hybrid" in result.stderr
    assert "expected 'human'" in result.stderr
    assert set(_ledger(failing)) == {"teacher"}
