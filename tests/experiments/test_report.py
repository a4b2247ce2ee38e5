"""The reproduce report on a real smoke run: every column recomputed by hand, the judge's line,
and ``blindtest make`` on the same run folder."""

from __future__ import annotations

import csv
import json
import re
import statistics
from pathlib import Path

import pytest
import torch
from PIL import Image

from hybrid_torchrl.algorithms.dqn import load_dqn
from hybrid_torchrl.algorithms.student import load_student
from hybrid_torchrl.cli import main
from hybrid_torchrl.data import ROLLOUT_KEYS, ExpertDataset
from hybrid_torchrl.envs.apple.game import REST
from hybrid_torchrl.evaluation.features import StateActionFeatures, state_key_of
from hybrid_torchrl.evaluation.games import COLUMNS
from hybrid_torchrl.evaluation.human_likeness import LIKENESS_COLUMNS
from hybrid_torchrl.evaluation.judge import TrajectoryJudge
from hybrid_torchrl.evaluation.metrics import action_change_rate, action_histogram_jsd
from hybrid_torchrl.evaluation.run_judge import RunJudge, judge_unavailable_reason
from hybrid_torchrl.experiments.config import load_config
from hybrid_torchrl.experiments.tasks import TASKS

AGENTS = ("human_proxy", "dqn", "il", "hybrid")
N_ACTIONS = 9
FEATURES = StateActionFeatures(N_ACTIONS)


def fit_run_judge(human: Path, machine: Path, *, human_label: str) -> RunJudge:
    return RunJudge.fit(
        human, machine, features=FEATURES, human_label=human_label, machine_label="dqn", seed=0
    )


def _rows(path: Path) -> dict[str, dict[str, str]]:
    with path.open() as file:
        return {row["agent"]: row for row in csv.DictReader(file)}


def _num(text: str) -> float | None:
    return None if text == "" else float(text)


def _close(text: str, value: float) -> bool:
    # results.csv keeps 4 significant digits below 1 and 2 decimals above.
    return _num(text) == pytest.approx(value, rel=1e-3, abs=5e-3)


@pytest.fixture(scope="module")
def config():
    return load_config("apple", "smoke")


@pytest.fixture(scope="module")
def human_test(apple_smoke_run, config):
    human = ExpertDataset.open(apple_smoke_run / "data" / "human_proxy")
    _, test = human.split(
        test_size=config.student.test_size, train_size=config.student.train_size, seed=config.seed
    )
    return test[:]


@pytest.mark.slow
def test_results_csv_keeps_the_columns_and_adds_identified_as_human(apple_smoke_run):
    with (apple_smoke_run / "results.csv").open() as file:
        header = next(csv.reader(file))
    assert tuple(header) == (*COLUMNS, *LIKENESS_COLUMNS)
    rows = _rows(apple_smoke_run / "results.csv")
    assert tuple(rows) == AGENTS
    for row in rows.values():
        assert 0.0 <= float(row["judge_human_pct"]) <= 100.0
        low, pct, high = (
            float(row[f"identified_as_human_{part}"]) for part in ("low", "pct", "high")
        )
        assert 0.0 <= low <= pct <= high <= 100.0
    assert rows["human_proxy"]["human_agreement"] == ""  # nothing to compare the proxy with


@pytest.mark.slow
def test_scores_and_behaviour_columns_recomputed_from_the_rollouts(apple_smoke_run, human_test):
    rows = _rows(apple_smoke_run / "results.csv")
    human_actions = human_test["action"].reshape(-1)
    for agent in AGENTS:
        rollouts = ExpertDataset.open(apple_smoke_run / "rollouts" / agent)
        rewards = rollouts.td["next", "reward"].reshape(-1)
        scores = [float(rewards[start:end].sum()) for start, end in rollouts.episodes]
        row = rows[agent]
        assert int(row["episodes"]) == len(scores) == 20
        assert _close(row["average"], sum(scores) / len(scores)), agent
        assert _close(row["max"], max(scores)) and _close(row["min"], min(scores))
        assert _close(row["std"], statistics.stdev(scores))
        actions = rollouts.td["action"].reshape(-1)
        counts = torch.bincount(actions, minlength=N_ACTIONS).double()
        human_counts = torch.bincount(human_actions, minlength=N_ACTIONS).double()
        p, q = counts / counts.sum(), human_counts / human_counts.sum()
        m = (p + q) / 2

        def kl(a: torch.Tensor, m: torch.Tensor = m) -> float:
            used = a > 0  # 0 log 0 = 0
            return (a[used] * (a[used] / m[used]).log2()).sum().item()

        assert _close(row["action_jsd_to_human"], 0.5 * kl(p) + 0.5 * kl(q))
        assert _close(
            row["action_jsd_to_human"], action_histogram_jsd(actions, human_actions, N_ACTIONS)
        )
        # Change rate by hand: pairs of consecutive steps inside one episode.
        changed = pairs = 0
        for start, end in rollouts.episodes:
            episode = actions[start:end]
            changed += int((episode[1:] != episode[:-1]).sum())
            pairs += end - start - 1
        assert _close(row["action_change_rate"], changed / pairs)
        done = rollouts.td["next", "done"]
        assert _close(row["action_change_rate"], action_change_rate(actions, done=done))


@pytest.mark.slow
def test_agreement_recomputed_with_the_trained_agents(apple_smoke_run, config, human_test):
    rows = _rows(apple_smoke_run / "results.csv")
    human_actions = human_test["action"].reshape(-1)
    env = TASKS["apple"](config).make_env(1, config.seed, "cpu")
    teacher = load_dqn(env, apple_smoke_run / "teacher", config.dqn)
    hybrid = load_student(
        env, apple_smoke_run / "students" / "hybrid", config.student, rest_action=REST
    )
    env.close()
    with torch.no_grad():
        q_values = teacher(human_test.clone())["action_value"]
        logits = hybrid(human_test.clone())["logits"]
    dqn_agreement = (q_values.argmax(-1) == human_actions).double().mean().item()
    hybrid_agreement = (logits.argmax(-1) == human_actions).double().mean().item()
    assert _close(rows["dqn"]["human_agreement"], dqn_agreement)
    assert _close(rows["hybrid"]["human_agreement"], hybrid_agreement)


@pytest.mark.slow
def test_identified_as_human_matches_a_judge_trained_by_hand(apple_smoke_run):
    """The judge is trained on data/human_proxy vs data/rl_expert, then scores the rollouts."""
    rows = _rows(apple_smoke_run / "results.csv")

    def episodes(path: Path) -> list:
        dataset = ExpertDataset.open(path)
        return [dataset.episode(i).select("state", "action") for i in range(dataset.num_episodes)]

    judge = TrajectoryJudge(16, feature_keys=("state",), n_actions=N_ACTIONS)
    report = judge.fit(
        episodes(apple_smoke_run / "data" / "human_proxy"),
        episodes(apple_smoke_run / "data" / "rl_expert"),
        seed=0,
        epochs=20,
    )
    saved = json.loads((apple_smoke_run / "judge.json").read_text())
    assert saved["heldout_accuracy"] == report.heldout_accuracy
    assert saved["n_test_windows"] == list(report.n_test_windows)
    assert saved["inputs"] == ["state", "action"] and saved["machine_label"] == "dqn"
    pct = {}
    for agent in AGENTS:
        pct[agent] = judge.identified_as_human_pct(episodes(apple_smoke_run / "rollouts" / agent))
        assert _close(rows[agent]["judge_human_pct"], pct[agent]), agent
    # The proxy's fresh games look like the proxy's recorded ones; the teacher's do not.
    assert report.heldout_accuracy > 0.6
    assert pct["human_proxy"] > 80.0 > 20.0 > pct["dqn"]


@pytest.mark.slow
def test_report_states_what_the_judge_was_trained_on_and_its_accuracy(apple_smoke_run):
    report = (apple_smoke_run / "report.md").read_text()
    saved = json.loads((apple_smoke_run / "judge.json").read_text())
    assert "Identified as human (%) [95 % CI]" in report
    assert "trained on **`human_proxy` vs `dqn` data**" in report
    match = re.search(
        r"held-out balanced accuracy \*\*([0-9.]+)\*\* .* on (\d+) \+ (\d+) windows of (\d+) \+ "
        r"(\d+) held-out episodes",
        report,
    )
    assert match is not None, report
    assert float(match[1]) == pytest.approx(saved["heldout_accuracy"], abs=5e-4)
    assert [int(match[i]) for i in (2, 3)] == saved["n_test_windows"]
    assert [int(match[i]) for i in (4, 5)] == saved["n_test_episodes"]
    assert "measures closeness to that script, not to people" in report


@pytest.mark.slow
def test_the_judge_scores_its_own_training_data_on_held_out_episodes_only(apple_smoke_run):
    human = apple_smoke_run / "data" / "human_proxy"
    machine = apple_smoke_run / "data" / "rl_expert"
    judge = fit_run_judge(human, machine, human_label="human")
    report = judge.report
    own = judge.identified_as_human_pct(ExpertDataset.open(human))
    assert own == pytest.approx(100.0 * report.heldout_accuracy_human)
    other = judge.identified_as_human_pct(ExpertDataset.open(machine))
    assert other == pytest.approx(100.0 * (1.0 - report.heldout_accuracy_machine))
    lines = "\n".join(judge.describe())
    assert "held-out human episodes" in lines and "`human` vs `dqn`" in lines


@pytest.mark.slow
def test_a_state_stored_under_another_key_is_found_through_the_metadata(apple_smoke_run, tmp_path):
    # Run folders made before rollouts kept "state" stored it as "observation" and said so.
    source = ExpertDataset.open(apple_smoke_run / "rollouts" / "dqn")
    path = tmp_path / "renamed"
    with ExpertDataset.writer(
        path,
        source="agent",
        env_id=source.env_id,
        metadata={"state_key": "observation"},
        required_keys=ROLLOUT_KEYS,
    ) as writer:
        for index in range(3):
            episode = source.episode(index).clone()
            writer.add_episode(episode.rename_key_("state", "observation"))
    renamed = ExpertDataset.open(path)
    assert state_key_of(renamed) == "observation"
    episodes = FEATURES.episodes(renamed)
    assert set(episodes[0].keys()) == {"state", "action"}
    assert torch.equal(episodes[1]["state"], source.episode(1)["state"])

    judge = fit_run_judge(
        apple_smoke_run / "data" / "human_proxy",
        apple_smoke_run / "data" / "rl_expert",
        human_label="human_proxy",
    )
    first_three = judge.judge.identified_as_human_pct(FEATURES.episodes(source)[:3])
    assert judge.identified_as_human_pct(renamed) == first_three
    stateless = _without_state(source, tmp_path / "stateless")
    with pytest.raises(ValueError, match="no state vector under 'state'"):
        judge.identified_as_human_pct(stateless)


def _without_state(source: ExpertDataset, path: Path) -> ExpertDataset:
    with ExpertDataset.writer(
        path, source="agent", env_id=source.env_id, required_keys=ROLLOUT_KEYS
    ) as writer:
        writer.add_episode(source.episode(0).exclude("state", ("next", "state")).clone())
    return ExpertDataset.open(path)


@pytest.mark.slow
def test_too_short_a_recording_leaves_no_judge_and_says_why(apple_smoke_run, tmp_path):
    source = ExpertDataset.open(apple_smoke_run / "data" / "human_proxy")
    path = tmp_path / "one_game"
    with ExpertDataset.writer(path, source="human_proxy", env_id=source.env_id) as writer:
        writer.add_episode(source.episode(0).clone())
    reason = judge_unavailable_reason(path, apple_smoke_run / "data" / "rl_expert", window=16)
    assert reason is not None
    assert "1 episode(s) of at least 16 steps" in reason and str(path) in reason


@pytest.mark.slow
def test_blindtest_make_on_the_smoke_run(apple_smoke_run, capsys):
    # The smoke run's human rows are the proxy's: without --allow-proxy the kit is refused.
    assert main(["blindtest", "make", str(apple_smoke_run), "--seed", "0"]) == 2
    assert "--allow-proxy" in capsys.readouterr().err
    assert main(["blindtest", "make", str(apple_smoke_run), "--seed", "0", "--allow-proxy"]) == 0
    kit = apple_smoke_run / "blindtest"
    manifest = json.loads((kit / "manifest.json").read_text())
    labels = json.loads((kit / "labels.json").read_text())
    clips = sorted((kit / "clips").glob("clip_*.gif"))
    assert len(clips) == len(manifest["clips"]) == len(labels["clips"]) == 2 * len(AGENTS)
    assert {f"clip_{clip_id}.gif" for clip_id in manifest["clips"]} == {c.name for c in clips}
    assert set(manifest["clips"]) == set(labels["clips"])
    agents = [label["agent"] for label in labels["clips"].values()]
    assert sorted(agents) == sorted(AGENTS * 2)
    for label in labels["clips"].values():
        # The proxy is never presented as a person: its source stays human_proxy.
        expected = "human_proxy" if label["agent"] == "human_proxy" else "agent"
        assert label["source"] == expected
        assert label["fps"] == 10 and label["frames"] == 150  # 15 s at the game's 10 ticks/s
        assert label["dataset"] == f"rollouts/{label['agent']}"
    # What participants are shown names no agent.
    shown = json.dumps(manifest["clips"]) + "".join(c.name for c in clips)
    assert not any(agent in shown for agent in AGENTS)
    with Image.open(clips[0]) as gif:
        assert gif.n_frames == 150 and min(gif.size) >= 256
    assert (kit / "sample.gif").stat().st_size > 1000
    assert f"{2 * len(AGENTS)} clips of {len(AGENTS)} agents" in capsys.readouterr().out


@pytest.mark.slow
def test_without_a_state_vector_the_judge_reads_actions_only(apple_smoke_run, tmp_path):
    # Gopher's datasets hold frames and no state vector: the judge falls back to actions.
    paths = {}
    for name in ("human_proxy", "rl_expert"):
        source = ExpertDataset.open(apple_smoke_run / "data" / name)
        paths[name] = tmp_path / name
        with ExpertDataset.writer(
            paths[name], source=source.source, env_id=source.env_id, required_keys=ROLLOUT_KEYS
        ) as writer:
            for index in range(4):
                episode = source.episode(index).select(*ROLLOUT_KEYS)
                writer.add_episode(episode.clone())
    judge = fit_run_judge(
        paths["human_proxy"],
        paths["rl_expert"],
        human_label="human_proxy",
    )
    assert not judge.uses_state and judge.to_dict()["inputs"] == ["action"]
    assert "actions only (no state vector)" in judge.describe()[0]
    # A stateful rollout is judged on its actions alone too.
    pct = judge.identified_as_human_pct(ExpertDataset.open(apple_smoke_run / "rollouts" / "dqn"))
    assert 0.0 <= pct <= 100.0
