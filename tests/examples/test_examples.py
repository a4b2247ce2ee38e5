"""The examples, run at smoke size as a user runs them (``python examples/<name>/<name>.py
profile=smoke`` from the repository root, in a separate process), checked against what each
promises in examples/README.md from the files it writes."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

from hybrid_torchrl.data import ExpertDataset

REPO = Path(__file__).resolve().parents[2]


def run_example(name: str, run_dir: Path, *overrides: str) -> Path:
    """Runs ``examples/<name>/<name>.py profile=smoke`` with its Hydra run folder at
    ``run_dir`` and returns that folder."""
    command = [
        sys.executable,
        f"examples/{name}/{name}.py",
        "profile=smoke",
        f"hydra.run.dir={run_dir}",
        *overrides,
    ]
    # No network: a W&B logger chosen by an override stays offline.
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=280)
    assert result.returncode == 0, f"{' '.join(command)} failed:\n{result.stderr[-4000:]}"
    return run_dir


def read_scalar(run: Path, exp_name: str, metric: str) -> list[tuple[int, float]]:
    """The ``(step, value)`` rows a CSV logger wrote for ``metric``."""
    path = run / "logs" / exp_name / "scalars" / f"{metric}.csv"
    assert path.is_file(), f"no {metric!r} was logged (no {path})"
    with open(path, newline="") as handle:
        return [(int(step), float(value)) for step, value in csv.reader(handle)]


def check_datasets(run: Path) -> dict[str, ExpertDataset]:
    datasets = {}
    for source in ("rl_expert", "human_proxy"):
        dataset = ExpertDataset.open(run / "datasets" / source)
        # Scripted play is labelled as a proxy, never as a person.
        assert dataset.source == source
        assert dataset.num_episodes > 0
        datasets[source] = dataset
    return datasets


@pytest.mark.slow
def test_distill_mix_student_beats_a_random_policy(tmp_path: Path) -> None:
    run = run_example("distill_mix", tmp_path / "run")
    results = json.loads((run / "results.json").read_text())

    student, random = results["student"]["mean_return"], results["random"]["mean_return"]
    assert student > random, results
    # Well beyond luck: a student trained for a single step scores 1.7 times the random policy
    # at this seed, trained ones 8 to 12 times (seeds 0 to 4).
    assert student > 3 * random, results
    datasets = check_datasets(run)
    # The teacher's Q-values were recorded with its states, for the distillation term.
    assert "teacher_action_value" in datasets["rl_expert"].specs
    assert read_scalar(run, "distill_mix", "student/loss_distill")
    assert read_scalar(run, "distill_mix", "student/human_accuracy")


@pytest.mark.slow
def test_mixed_gail_logs_discriminator_accuracy_and_score(tmp_path: Path) -> None:
    run = run_example("mixed_gail", tmp_path / "run")
    frames_per_batch, batches = 1_000, 5  # profile/smoke.yaml

    steps = [frames_per_batch * (i + 1) for i in range(batches)]
    for metric in ("acc", "acc_policy", "acc_rl_expert", "acc_human"):
        rows = read_scalar(run, "mixed_gail", f"disc/{metric}")
        assert [step for step, _ in rows] == steps, metric
        assert all(0.0 <= value <= 1.0 for _, value in rows), (metric, rows)
    scores = read_scalar(run, "mixed_gail", "train/score/mean")
    assert scores
    # The env's score (Pendulum rewards lie in [-16.3, 0]), not the discriminator's reward,
    # which is positive.
    assert all(-16.3 * 200 <= value <= 0.0 for _, value in scores), scores
    check_datasets(run)
    results = json.loads((run / "results.json").read_text())
    assert math.isfinite(results["policy"]["mean_return"])


@pytest.mark.slow
def test_trainer_hooks_fire_inside_torchrl_trainer(tmp_path: Path) -> None:
    run = run_example("trainer_hooks", tmp_path / "run")
    frames_per_batch, batches = 1_000, 5  # profile/smoke.yaml
    results = json.loads((run / "results.json").read_text())

    # Each hook ran once per collected batch and the Trainer logged what it returned.
    assert results["hooks"]["disc_hook"] == {"calls": batches}
    assert results["hooks"]["score_hook"] == {"frames_seen": frames_per_batch * batches}
    steps = [frames_per_batch * (i + 1) for i in range(batches)]
    for metric in ("acc", "acc_policy", "acc_rl_expert", "acc_human", "loss_discriminator"):
        rows = read_scalar(run, "trainer_hooks", f"disc/{metric}")
        assert [step for step, _ in rows] == steps, metric
        if metric.startswith("acc"):
            assert all(0.0 <= value <= 1.0 for _, value in rows), (metric, rows)
    for stat in ("mean", "max", "min", "std", "count"):
        assert read_scalar(run, "trainer_hooks", f"train/score/{stat}")
    scores = read_scalar(run, "trainer_hooks", "train/score/mean")
    assert all(-16.3 * 200 <= value <= 0.0 for _, value in scores), scores
    check_datasets(run)


def test_pendulum_utils_copies_match() -> None:
    # Each GAIL example folder carries its own copy, so that it can be copied alone.
    first = (REPO / "examples" / "mixed_gail" / "pendulum_utils.py").read_text()
    second = (REPO / "examples" / "trainer_hooks" / "pendulum_utils.py").read_text()
    assert first == second
