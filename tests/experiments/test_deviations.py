"""The deviations table: every departure from the paper listed, with why, from the config."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from hybrid_torchrl.algorithms.dqn import DQNConfig
from hybrid_torchrl.cli import main
from hybrid_torchrl.experiments.config import (
    PROFILES,
    config_deviations,
    load_config,
    paper_departures,
)
from hybrid_torchrl.experiments.deviations import (
    NO_REASON,
    PAPER_SETTINGS,
    check_reasons,
    deviations,
)

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("env", sorted(PAPER_SETTINGS))
@pytest.mark.parametrize("profile", PROFILES)
def test_every_departure_of_a_shipped_profile_says_why(env, profile):
    rows = config_deviations(env, load_config(env, profile))
    unexplained = [row.key for row in rows if row.why == NO_REASON]
    assert unexplained == []
    for row in rows:
        assert row.kind in ("departs", "fills a gap")
        if row.kind == "departs":
            assert row.paper != row.ours


def test_paper_profile_lists_the_silent_choices_the_paper_leaves_open():
    keys = {row.key: row for row in config_deviations("gopher", load_config("gopher", "paper"))}
    # Table I says only "MSE": reward clipping and gradient clipping are this project's fills.
    assert keys["dqn.reward_clip"].kind == "fills a gap" and keys["dqn.reward_clip"].ours == "1.0"
    assert "DeepMind" in keys["dqn.reward_clip"].why
    assert keys["dqn.max_grad_norm"].ours == "10.0"
    for key in ("student.batch_size", "student.epochs", "evaluation.student_actions"):
        assert keys[key].kind == "fills a gap"
    # Values the paper states and the profile keeps are not listed.
    assert "dqn.lr" not in keys and "student.alpha" not in keys
    apple = {row.name: row for row in config_deviations("apple", load_config("apple", "paper"))}
    skip = apple["Frame skip (Table I)"]
    assert (skip.paper, skip.ours, skip.kind) == ("4", "1", "departs")


def test_a_command_line_override_is_listed_as_such():
    config = load_config("apple", "paper", ["dqn.lr=0.01", "student.alpha=0.93"])
    rows = {row.key: row for row in config_deviations("apple", config)}
    assert rows["dqn.lr"].why == "set on the command line" and rows["dqn.lr"].ours == "0.01"
    assert "student.alpha" not in rows  # the paper's value


def test_a_fill_that_leaves_its_source_needs_a_reason_of_its_own():
    config = load_config("gopher", "paper", ["dqn.target_update_interval=500"])
    rows = {row.key: row for row in deviations("gopher", config, {})}
    assert rows["dqn.target_update_interval"].why == NO_REASON
    rows = {row.key: row for row in deviations("gopher", config, {"dqn.lr": "x"})}
    assert rows["dqn.target_update_interval"].why == NO_REASON
    reasons = {"dqn.target_update_interval": "shorter runs"}
    rows = {row.key: row for row in deviations("gopher", config, reasons)}
    assert rows["dqn.target_update_interval"].why == "shorter runs"


def test_reasons_name_known_settings():
    with pytest.raises(ValueError, match=r"'dqn\.nope'.*expected one of"):
        check_reasons("apple", {"dqn.nope": "because"}, "apple/cpu")
    with pytest.raises(ValueError, match="non-empty"):
        check_reasons("apple", {"dqn.lr": " "}, "apple/cpu")
    assert paper_departures("apple", "cpu")["dqn.obs_key"].startswith("cpu budget")


def test_grad_clipping_is_an_option():
    assert DQNConfig().max_grad_norm == 10.0
    with pytest.raises(ValueError, match=r"dqn\.max_grad_norm must be >= 0.*-1"):
        DQNConfig(max_grad_norm=-1.0)


def test_the_torcs_cpu_profile_trains_its_discriminator_as_often_as_baselines_full_run() -> None:
    # With Baselines' schedule its 6e5 frames would make 200 discriminator steps, too few for
    # D to leave 0.5: the reward -log(1 - D) would stay a constant bonus for staying alive.
    paper, cpu = (load_config("torcs", profile).gail for profile in ("paper", "cpu"))
    assert cpu.total_frames < paper.total_frames / 5
    assert cpu.discriminator_steps >= 0.9 * paper.discriminator_steps, (
        cpu.discriminator_steps,
        paper.discriminator_steps,
    )


def test_deviations_command_prints_the_table(capsys):
    assert main(["deviations", "torcs", "--profile", "cpu"]) == 0
    out = capsys.readouterr().out
    assert "| Total timesteps (Table III) | `ddpg.total_frames` | 10,000,000 | 300,000 |" in out


def test_readme_holds_the_generated_tables():
    spec = importlib.util.spec_from_file_location(
        "readme_deviations", ROOT / "scripts" / "readme_deviations.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    text = (ROOT / "README.md").read_text()
    assert module.updated(text) == text, "run: python scripts/readme_deviations.py"


@pytest.mark.parametrize("profile", PROFILES)
def test_the_torcs_students_drive_as_baselines_evaluates_them(profile) -> None:
    # Baselines' GAIL evaluates with stochastic_policy=False; drawn actions are the profile's
    # departure to explain, not the default.
    assert load_config("torcs", profile).evaluation.student_actions == "greedy"
    rows = {row.key: row for row in config_deviations("torcs", load_config("torcs", profile))}
    row = rows["evaluation.student_actions"]
    assert (row.ours, row.kind) == ("greedy", "fills a gap") and "Baselines" in row.why
    sampled = load_config("torcs", profile, ["evaluation.student_actions=sample"])
    rows = {row.key: row for row in config_deviations("torcs", sampled)}
    assert rows["evaluation.student_actions"].why == "set on the command line"
