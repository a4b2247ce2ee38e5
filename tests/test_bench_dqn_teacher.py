"""``benchmarks/bench_dqn_teacher.py``: its SB3 baseline sees exactly the teacher's observation,
gets the profile's settings, and the script prints its figures through ``hybrid-torchrl bench``.

No wall-clock assertions: the figures' values are only checked to be there and positive.
"""

from __future__ import annotations

import csv
import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from hybrid_torchrl.apps import bench
from hybrid_torchrl.cli import main
from hybrid_torchrl.envs.atari import make_gopher_env
from hybrid_torchrl.experiments.config import load_config

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def script():
    sys.path.insert(0, str(BENCHMARKS))
    spec = importlib.util.spec_from_file_location(
        "bench_dqn_teacher", BENCHMARKS / "bench_dqn_teacher.py"
    )
    module = importlib.util.module_from_spec(spec)
    # Its dataclasses look their module up in sys.modules.
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_the_sb3_env_gives_the_teacher_envs_states_rewards_and_resets(script):
    # 600-step games of 2 envs over 800 steps: truncations, and a lost carrot that is terminal
    # while the game goes on (seed 3, these actions).
    options = {
        "frame_stack": 4,
        "max_episode_steps": 600,
        "compact_state": True,
        "terminal_on_life_loss": True,
    }
    ours = make_gopher_env(2, seed=3, **options)
    theirs = script.gopher_state_vec_env(2, **options)
    theirs.seed(3)
    state = theirs.reset()
    td = ours.reset()
    np.testing.assert_array_equal(td["state"].numpy(), state)
    rng = np.random.default_rng(0)
    truncations = terminations = 0
    for step in range(800):
        actions = rng.integers(0, 8, 2)
        td["action"] = torch.as_tensor(actions)
        out, td = ours.step_and_maybe_reset(td)
        theirs.step_async(actions)
        state, reward, dones, infos = theirs.step_wait()
        done = out["next", "done"].numpy().reshape(-1)
        truncated = (out["next", "truncated"] & ~out["next", "terminated"]).numpy().reshape(-1)
        np.testing.assert_array_equal(dones, done, err_msg=f"step {step}")
        np.testing.assert_array_equal(reward, out["next", "reward"].numpy().reshape(-1))
        for i in np.flatnonzero(dones):
            np.testing.assert_array_equal(
                infos[i]["terminal_observation"], out["next", "state"][i].numpy()
            )
            assert infos[i]["TimeLimit.truncated"] == bool(truncated[i])
        # After the reset: the new game's state, or the same game's with no last action.
        np.testing.assert_array_equal(state, td["state"].numpy(), err_msg=f"step {step}")
        truncations += int(truncated.sum())
        terminations += int(out["next", "terminated"].sum())
    assert truncations >= 1 and terminations >= 1, (truncations, terminations)
    theirs.close()
    ours.close()


def test_the_sb3_env_clips_or_scales_rewards_as_the_teacher_does(script):
    clipped = script.gopher_state_vec_env(2, compact_state=True, reward_clip=1.0)
    real = script.gopher_state_vec_env(2, compact_state=True)
    rng = np.random.default_rng(0)
    for env in (clipped, real):
        env.seed(0)
        env.reset()
    seen = []
    for _ in range(300):  # random play fills a hole (20 points) within these steps
        actions = rng.integers(0, 8, 2)
        clipped.step_async(actions)
        real.step_async(actions)
        reward = real.step_wait()[1]
        np.testing.assert_array_equal(clipped.step_wait()[1], np.clip(reward, -1.0, 1.0))
        seen.append(reward)
    assert np.concatenate(seen).max() == 20.0
    scaled = script.gopher_state_vec_env(2, compact_state=True, reward_scale=0.05)
    real = script.gopher_state_vec_env(2, compact_state=True)
    for env in (scaled, real):
        env.seed(0)
        env.reset()
    rng = np.random.default_rng(0)
    for _ in range(300):
        actions = rng.integers(0, 8, 2)
        scaled.step_async(actions)
        real.step_async(actions)
        np.testing.assert_allclose(scaled.step_wait()[1], real.step_wait()[1] * 0.05)
    with pytest.raises(ValueError, match="compact_state=True"):
        script.gopher_state_vec_env(1, compact_state=False)


def test_sb3_gets_the_profiles_settings_and_update_ratio(script):
    dqn = load_config("gopher", "cpu").dqn
    setup = script.profile_setup(4 * dqn.frames_per_batch, dqn.frames_per_batch, seed=0)
    assert setup.dqn.total_frames == 4 * dqn.frames_per_batch
    assert setup.dqn.eval_every == 0 and setup.game_options["compact_state"]
    names = ("num_envs", "batch_size", "hidden", "lr", "gamma", "n_steps", "update_every")
    for name in (*names, "reward_clip", "reward_scale"):
        assert getattr(setup.dqn, name) == getattr(dqn, name)
    # The first figure's loop runs in one process; the async row is the other.
    assert setup.collector.backend == "single"
    arguments = script.sb3_arguments(setup)
    train_freq, unit = arguments["train_freq"]
    assert unit == "step"
    # Gradient updates per collected frame: ours one per update_every frames.
    frames_per_rollout = train_freq * dqn.num_envs
    assert frames_per_rollout == dqn.frames_per_batch
    assert arguments["gradient_steps"] == max(1, dqn.frames_per_batch // dqn.update_every)
    # A target copy after as many frames as ours makes its updates in.
    assert arguments["target_update_interval"] == dqn.target_update_interval * dqn.update_every
    assert arguments["policy_kwargs"]["net_arch"] == list(dqn.hidden)
    assert arguments["batch_size"] == dqn.batch_size
    assert arguments["buffer_size"] == dqn.buffer_size
    # Ours updates after every batch that ends at or past learning_starts; SB3 once more than
    # its learning_starts frames are in (the script checks both made the same updates).
    assert setup.expected_updates == 4 * arguments["gradient_steps"]
    assert arguments["learning_starts"] == dqn.frames_per_batch - 1
    later = script.profile_setup(4 * dqn.frames_per_batch, dqn.frames_per_batch + 1, seed=0)
    assert later.expected_updates == 3 * arguments["gradient_steps"]
    with pytest.raises(ValueError, match="multiple of the profile's dqn.frames_per_batch"):
        script.profile_setup(dqn.frames_per_batch + 1, 0, seed=0)


def test_the_script_is_a_bench_benchmark():
    assert bench.available_benchmarks()["dqn_teacher"].name == "bench_dqn_teacher.py"


@pytest.mark.slow  # a fresh Python process; two tiny training runs of each, plus a warm-up
def test_bench_runs_it_and_tabulates_both_figures_with_ratios(tmp_path, capsys, monkeypatch):
    # the script's own temporary directory, to see that SB3 leaves no log folder there
    scratch = tmp_path / "tmp"
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))
    batch = load_config("gopher", "cpu").dqn.frames_per_batch
    tiny = f"--frames {2 * batch} --learning-starts {batch} --warmup-frames {batch} --repeats 1"
    out = tmp_path / "out"
    # Shorter than the test's own timeout: a hang ends with the script's stacks in stderr.
    command = ["bench", "dqn_teacher", "--quick", "--out", str(out), "--timeout", "240"]
    code = main([*command, f"--script-args={tiny}"])
    assert code == 0, capsys.readouterr().err
    with open(out / "bench.csv", newline="") as handle:
        rows = {row["metric"]: row for row in csv.DictReader(handle)}
    assert set(rows) == {
        "frames_per_s_with_updates",
        "frames_per_s_whole_run",
        "frames_per_s_with_updates_async_collector",
    }
    for row in rows.values():
        assert row["benchmark"] == "dqn_teacher"
        assert row["baseline"].startswith("stable-baselines3 ")
        assert float(row["value"]) > 0 and float(row["ratio"]) > 0
    markdown = (out / "bench.md").read_text()
    assert "## dqn_teacher (ok," in markdown
    assert "torch threads: 1" in markdown
    assert "profile: gopher/cpu" in markdown and "stable-baselines3" in markdown
    assert "repeat 1: training loop ours" in markdown
    assert "with the async collector" in markdown
    # the env-alone ceiling beside the goal's frames/s
    assert re.search(r"the env alone \(ALE step and compact state.*\): \d+ frames/s", markdown)
    assert not list(scratch.glob("SB3-*"))
