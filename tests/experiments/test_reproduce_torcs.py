"""``hybrid-torchrl reproduce torcs``: the continuous chain on the real TORCS, and its table.

The end-to-end tests need TORCS (``hybrid-torchrl torcs install``, which scripts/test.sh runs) and
fail, not skip, without it. The driving-table tests at the end use hand-made datasets only.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hybrid_torchrl.cli import main
from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.envs.torcs import ENV_ID, FEATURE_SLICES
from hybrid_torchrl.evaluation.driving import COLUMNS
from hybrid_torchrl.evaluation.human_likeness import LIKENESS_COLUMNS
from hybrid_torchrl.evaluation.metrics import distribution_distance
from hybrid_torchrl.experiments.config import load_config
from hybrid_torchrl.experiments.layout import RunLayout
from hybrid_torchrl.experiments.tasks.torcs import torcs_task
from tests.evaluation.test_driving import torcs_episode

CLI = [sys.executable, "-m", "hybrid_torchrl.cli"]
STAGES = ("human", "teacher", "rl_expert", "gail", "hybrid", "evaluate", "footage", "report")
AGENTS = ("human_proxy", "ddpg", "gail", "hybrid")


def _command(run: Path, *extra: str) -> list[str]:
    return [
        *CLI,
        "reproduce",
        "torcs",
        "--profile",
        "smoke",
        "--run-dir",
        str(run),
        "--no-progress",
        *extra,
    ]


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (Linux's /proc)."""
    children = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            children.append(int(stat.parent.name))
    return children


def _files(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder``: its size and modification time."""
    stats = {str(path): path.stat() for path in folder.rglob("*") if path.is_file()}
    return {path: (stat.st_size, stat.st_mtime_ns) for path, stat in stats.items()}


def _ledger(run: Path) -> dict:
    try:
        return json.loads((run / "stages.json").read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return {}


def _rows(run: Path) -> dict[str, dict[str, str]]:
    with (run / "results.csv").open() as file:
        reader = csv.DictReader(file)
        assert tuple(reader.fieldnames) == (*COLUMNS, *LIKENESS_COLUMNS)
        return {row["agent"]: row for row in reader}


@pytest.mark.torcs
@pytest.mark.slow
@pytest.mark.timeout(600)
def test_smoke_chain_killed_resumes_to_the_full_table_then_skips_every_stage(tmp_path):
    run = tmp_path / "run"
    command = _command(run)
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 400
    # Kill it once GAIL has written a checkpoint: inside the GAIL stage, or a little after it.
    # The profile runs two stages at once (parallel_stages: 2): GAIL beside the teacher.
    while (
        time.monotonic() < deadline and not (run / "students" / "gail" / "checkpoint.pt").exists()
    ):
        assert process.poll() is None, process.stderr.read().decode()[-3000:]
        time.sleep(0.05)
    stage_processes = _children(process.pid)
    assert stage_processes, "no stage ran in a process of its own"
    process.send_signal(signal.SIGKILL)
    process.wait()
    # The stages' processes end with the chain's: none goes on writing into the run.
    written = _files(run)
    time.sleep(10.0)
    assert _files(run) == written
    before = _ledger(run)
    assert "human" in before and "report" not in before
    human = ExpertDataset.open(run / "data" / "human_proxy")
    assert human.source == "human_proxy" and human.num_episodes == 4
    assert human.env_id == ENV_ID and human.user_metadata["action_repeat"] == 5

    result = subprocess.run(command, capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stderr[-3000:]
    after = _ledger(run)
    assert set(after) == set(STAGES)
    for name in before:
        assert after[name] == before[name], f"{name} was redone"  # same finish time and facts
        assert f"{name}: already finished, skipped" in result.stdout

    # The DDPG teacher is the best of its validation races (ddpg.eval_every=300 of 600 frames).
    evaluations = json.loads((run / "teacher" / "evaluations.json").read_text())
    assert [frames for frames, _ in evaluations["evaluations"]] == [300, 600]
    assert evaluations["best"]["score"] == max(s for _, s in evaluations["evaluations"])

    # The table: every agent, every column, recomputed from its rollouts.
    rows = _rows(run)
    assert list(rows) == list(AGENTS)
    judge = json.loads((run / "judge.json").read_text())
    assert "unavailable" not in judge, judge
    human = ExpertDataset.open(run / "data" / "human_proxy")

    def written(value: float):
        """``value`` as results.csv holds it: two decimals above 1, four significant digits
        below."""
        return pytest.approx(value, rel=1e-3, abs=5e-3)

    for agent, row in rows.items():
        rollouts = ExpertDataset.open(run / "rollouts" / agent)
        assert rollouts.num_episodes == int(row["episodes"]) == 2
        finals = {
            name: [float(rollouts.td["next", name][end - 1]) for _, end in rollouts.episodes]
            for name in (
                "distance_raced",
                "laps",
                "collisions",
                "obstacle_collisions",
                "offtrack_events",
            )
        }
        assert float(row["distance_mean"]) == written(sum(finals["distance_raced"]) / 2)
        assert float(row["laps_mean"]) == sum(finals["laps"]) / 2 == 0.0  # no lap of 2 km
        assert float(row["collisions_mean"]) == written(sum(finals["collisions"]) / 2)
        assert float(row["obstacle_collisions_mean"]) == written(
            sum(finals["obstacle_collisions"]) / 2
        )
        assert all(
            o <= c for o, c in zip(finals["obstacle_collisions"], finals["collisions"], strict=True)
        )
        assert float(row["offtrack_mean"]) == written(sum(finals["offtrack_events"]) / 2)
        speeds = rollouts.td["next", "speed"].double()
        per_episode = [speeds[s:e].mean().item() for s, e in rollouts.episodes]
        assert float(row["speed_mean"]) == written(sum(per_episode) / 2)
        steer = distribution_distance(rollouts.td["action"][..., 0], human.td["action"][..., 0])
        assert float(row["steer_distance"]) == pytest.approx(steer, rel=1e-3, abs=1e-4)
        # A window fits in an episode: the judge's figure is a percentage; else it is empty.
        longest = max(rollouts.episode_lengths)
        if longest >= judge["window"]:
            assert 0.0 <= float(row["judge_human_pct"]) <= 100.0, agent
        else:
            assert row["judge_human_pct"] == "", agent
        # The two-sample test: a percentage inside its interval, or empty for an agent with
        # fewer than two episodes of a window's length.
        windows = sum(length >= judge["window"] for length in rollouts.episode_lengths)
        if agent == "human_proxy" or windows >= 2:
            low, pct, high = (
                float(row[f"identified_as_human_{part}"]) for part in ("low", "pct", "high")
            )
            assert 0.0 <= low <= pct <= high <= 100.0, agent
        else:
            assert row["identified_as_human_pct"] == "", agent
    assert float(rows["human_proxy"]["distance_mean"]) > 50.0  # the proxy drives off the grid

    # Evaluation is not in-sample. The parked cars stand elsewhere in every episode, drawn from
    # its env's seed, and an episode's first observation shows where: the recorded episodes all
    # differ (so none that the judge holds out is one it trained on), every agent is evaluated
    # on the same placements, and none of them is a recorded episode's.
    def placements(path: Path) -> list[tuple[float, ...]]:
        data = ExpertDataset.open(path)
        first = data.td["observation"][[start for start, _ in data.episodes]]
        return [tuple(row.tolist()) for row in first[:, FEATURE_SLICES["opponents"]]]

    recorded = {name: placements(run / "data" / name) for name in ("human_proxy", "rl_expert")}
    for name, seen in recorded.items():
        assert len(set(seen)) == len(seen) and all(min(p) < 1.0 for p in seen), name
    evaluated_on = {agent: placements(run / "rollouts" / agent) for agent in AGENTS}
    assert len({tuple(p) for p in evaluated_on.values()}) == 1, evaluated_on
    assert not set(evaluated_on["ddpg"]) & {p for seen in recorded.values() for p in seen}
    assert rows["human_proxy"]["action_mse"] == "" and rows["ddpg"]["action_loglik"] == ""
    for agent in ("ddpg", "gail", "hybrid"):
        assert math.isfinite(float(rows[agent]["action_mse"]))
    for agent in ("gail", "hybrid"):
        assert math.isfinite(float(rows[agent]["action_loglik"]))
    rl = ExpertDataset.open(run / "data" / "rl_expert")
    assert rl.source == "rl_expert" and rl.num_episodes == 3
    gail = json.loads((run / "students" / "hybrid" / "imitation.json").read_text())
    assert gail["alpha"] == 0.5 and gail["sources"] == {
        "rl_expert": "rl_expert",
        "human": "human_proxy",
    }
    assert json.loads((run / "students" / "gail" / "imitation.json").read_text())["alpha"] == 0.0

    report = (run / "report.md").read_text()
    assert "human-proxy data (`human_proxy`), not human play" in report
    assert "## Driving" in report and "## Human-likeness: a two-sample test per agent" in report
    assert "## Controls" in report and "## Secondary judge" in report
    # The students are Baselines' plain Gaussians (base.yaml): they drive their clipped means.
    assert "take their Gaussian's mean, clipped to the action's bounds" in report
    assert "of the human's actions as they are" in report
    for agent in ("gail", "hybrid"):
        assert ExpertDataset.open(run / "rollouts" / agent).td["action"].abs().max() <= 1.0
    for chart in ("distance.png", "speed.png", "training_curves.png"):
        assert (run / chart).stat().st_size > 1000
    layout = RunLayout(run, teacher="ddpg", students=("gail", "hybrid"))
    for name in layout.trained_agents:
        assert layout.scalar_log(name, "train/score/mean").exists()

    # Once finished, a run skips every stage and changes nothing.
    again = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    for name in STAGES:
        assert f"{name}: already finished, skipped" in again.stdout
    assert _ledger(run) == after

    # `evaluate` plays every agent again, here for 3 episodes each, and redoes no training.
    evaluated = subprocess.run(
        [*CLI, "evaluate", str(run), "--episodes", "3", "--no-progress"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    ledger = _ledger(run)
    for name in ("human", "teacher", "rl_expert", "gail", "hybrid"):
        assert ledger[name] == after[name]
    assert {agent: int(row["episodes"]) for agent, row in _rows(run).items()} == {
        agent: 3 for agent in AGENTS
    }
    for agent in AGENTS:
        assert ExpertDataset.open(run / "rollouts" / agent).num_episodes == 3


@pytest.mark.torcs
@pytest.mark.parametrize(
    ("override", "named"),
    [
        ("ddpg.bogus=1", "ddpg.bogus"),
        ("+gail.bogus=1", "bogus"),
        ("env.obstacles=12", "env.obstacles"),
        ("env.track=nowhere", "nowhere"),
        ("ddpg.tau=10", "ddpg.tau"),
        ("+human_proxy.reaction=3", "reaction"),
        ("human_proxy.reaction_steps=-1", "reaction_steps"),
        ("hybrid_alpha=1.5", "hybrid_alpha"),
    ],
)
def test_bad_override_fails_at_start_naming_the_key(tmp_path, capsys, override, named):
    run = tmp_path / "run"
    code = main(
        [
            "reproduce",
            "torcs",
            "--profile",
            "smoke",
            "--run-dir",
            str(run),
            "--no-progress",
            override,
        ]
    )
    assert code == 2
    error = capsys.readouterr().err
    assert named in error, error
    assert not run.exists()  # nothing started


@pytest.mark.torcs
def test_human_option_refuses_data_that_is_not_a_person_s(tmp_path, capsys):
    fake = tmp_path / "proxy"
    with ExpertDataset.writer(fake, source="human_proxy", env_id=ENV_ID) as writer:
        writer.add_episode(torcs_episode(8))
    run = tmp_path / "run"
    code = main(
        ["reproduce", "torcs", "--profile", "smoke", "--run-dir", str(run), "--human", str(fake)]
    )
    assert code == 2
    assert "expected 'human'" in capsys.readouterr().err
    assert "human" not in _ledger(run)
    # A run folder whose demonstrations came from the proxy cannot switch to a person's.
    (run / "stages.json").write_text(json.dumps({"human": {"source": "human_proxy"}}))
    code = main(
        ["reproduce", "torcs", "--profile", "smoke", "--run-dir", str(run), "--human", str(fake)]
    )
    assert code == 2
    assert "started with 'human_proxy' demonstrations" in capsys.readouterr().err


def test_only_the_teacher_s_training_races_start_elsewhere():
    config = load_config("torcs", "smoke", ["env.teacher_start_spread=250"])
    task = torcs_task(config)
    assert task.make_teacher_env.keywords["options"]["start_spread"] == 250.0
    # Validation (the eval env), recording and evaluation races start at one place.
    for factory in (task.make_env, task.eval_env):
        assert "start_spread" not in factory.keywords["options"]
    with pytest.raises(ValueError, match="teacher_start_spread must be >= 0"):
        load_config("torcs", "smoke", ["env.teacher_start_spread=-1"])


def test_the_training_races_can_last_longer_than_the_recordings():
    default = torcs_task(load_config("torcs", "smoke"))
    for factory in (default.teacher_env, default.student_env, default.make_env):
        assert factory.keywords["seconds"] == 4.0  # the smoke recordings' length
    task = torcs_task(load_config("torcs", "smoke", ["env.training_episode_seconds=6"]))
    assert task.teacher_env.keywords["seconds"] == task.student_env.keywords["seconds"] == 6.0
    # The students' races are the recordings' in all but their length.
    assert task.student_env.keywords["options"] == task.make_env.keywords["options"]
    # Recording keeps the demonstrations' length, evaluation its own.
    assert task.make_env.keywords["seconds"] == 4.0
    assert task.eval_env.keywords["seconds"] == 6.0
    with pytest.raises(ValueError, match=r"training_episode_seconds must be > 0 or null, got 0"):
        load_config("torcs", "smoke", ["env.training_episode_seconds=0"])
