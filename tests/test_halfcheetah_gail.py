"""The HalfCheetah GAIL benchmark's own side (``benchmarks/halfcheetah/pipeline.py`` and
``benchmarks/bench_halfcheetah_gail.py``) on tiny budgets; the imitation venv is not needed.

The human proxy here is a scripted controller, labelled ``human_proxy``; nothing is ``human``.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))

from halfcheetah import pipeline  # noqa: E402


def _bench_module():
    spec = importlib.util.spec_from_file_location(
        "bench_halfcheetah_gail", BENCHMARKS / "bench_halfcheetah_gail.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(autouse=True)
def _one_thread():
    # Small networks on a shared 2-core machine: more threads only contend.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_normalised_return_on_known_numbers():
    assert pipeline.normalised_return(50.0, -100.0, 200.0) == pytest.approx(0.5)
    assert pipeline.normalised_return(-100.0, -100.0, 200.0) == 0.0
    assert pipeline.normalised_return(200.0, -100.0, 200.0) == 1.0
    assert pipeline.normalised_return(350.0, -100.0, 200.0) == pytest.approx(1.5)
    with pytest.raises(ValueError, match="must exceed the random policy"):
        pipeline.normalised_return(1.0, 10.0, 10.0)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"gail_steps": 100}, "gail_steps must be at least one discriminator round"),
        ({"expert_steps": 0}, "expert_steps must be a positive int"),
        ({"expert_warmup": 100_000}, "expert_warmup must lie in"),
        ({"eval_episodes": -1}, "eval_episodes must be a positive int"),
        ({"alphas": [0.0, 1.5]}, r"each alpha must lie in \[0, 1\], got 1.5"),
        ({"alphas": [0.5, 0.5]}, "alphas must not repeat"),
        ({"expert_hidden": []}, "expert_hidden must be a non-empty list"),
    ],
)
def test_budget_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        pipeline.Budget(**kwargs)


def test_the_envs_direct_readers_give_what_torchrls_gym_wrapper_gives():
    import gymnasium as gym
    from torchrl.envs import GymWrapper

    ours = pipeline.make_env(1, 3, episode_steps=40)
    theirs = GymWrapper(
        pipeline._Float32Observation(gym.make(pipeline.ENV_ID, max_episode_steps=40)),
        device="cpu",
    )
    theirs.set_seed(3)
    for spec in ("full_observation_spec", "full_action_spec", "full_reward_spec"):
        assert getattr(ours, spec) == getattr(theirs, spec), spec
    # the same random actions (torch's generator), 100 steps over two time-limit resets
    torch.manual_seed(0)
    first = ours.rollout(100, break_when_any_done=False)
    torch.manual_seed(0)
    second = theirs.rollout(100, break_when_any_done=False)
    assert int(first["next", "truncated"].sum()) == 2
    assert set(first.keys(True, True)) == set(second.keys(True, True))
    for key in first.keys(True, True):
        a, b = first[key], second[key]
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), key


def test_gail_budget_rounds_down_to_whole_discriminator_rounds():
    budget = pipeline.Budget(gail_steps=10_000, frames_per_batch=1024)
    assert budget.round_frames == 3072
    assert budget.gail_frames == 9216


def test_bench_options_are_checked(tmp_path):
    bench = _bench_module()
    with pytest.raises(ValueError, match="comma-separated numbers"):
        bench.budget_from_args(bench.parse_args(["--alphas", "0,half"]))
    with pytest.raises(ValueError, match="--jobs must be >= 1, got 0"):
        bench.budget_from_args(bench.parse_args(["--jobs", "0"]))
    with pytest.raises(ValueError, match="--expert-hidden must be comma-separated ints"):
        bench.budget_from_args(bench.parse_args(["--expert-hidden", "64,x"]))
    with pytest.raises(ValueError, match="--imitation-sources must list some of"):
        bench.parse_sources("rl_expert,human")
    assert bench.parse_sources("human_proxy") == ["human_proxy"]
    # The full mode needs the imitation venv and says how to make it, before any work starts.
    with pytest.raises(FileNotFoundError, match="scripts/setup-imitation.sh"):
        bench.main(["--imitation-venv", str(tmp_path / "missing"), "--work-dir", str(tmp_path)])
    assert not (tmp_path / "expert").exists()


def _linear_actor(weight: torch.Tensor) -> TensorDictModule:
    net = torch.nn.Linear(weight.shape[1], weight.shape[0], bias=False)
    net.weight.data.copy_(weight)
    return TensorDictModule(
        torch.nn.Sequential(net, torch.nn.Tanh()), in_keys=["observation"], out_keys=["action"]
    )


def test_human_proxy_decides_late_holds_weakens_and_restarts_with_episodes():
    actor = _linear_actor(torch.eye(2))
    proxy = pipeline.HumanProxyPolicy(actor, decision_every=3, gain=0.5, noise=0.0)

    def step(obs: list[float], init: bool = False) -> torch.Tensor:
        td = TensorDict(
            {"observation": torch.tensor(obs), "is_init": torch.tensor([init])}, batch_size=[]
        )
        return proxy(td).get("action")

    first = step([1.0, -1.0], init=True)
    expected = 0.5 * torch.tanh(torch.tensor([1.0, -1.0]))
    torch.testing.assert_close(first, expected)
    # Held for three steps whatever it sees, then a new decision on the latest observation.
    torch.testing.assert_close(step([0.0, 0.0]), expected)
    torch.testing.assert_close(step([0.0, 0.0]), expected)
    torch.testing.assert_close(step([2.0, 0.0]), 0.5 * torch.tanh(torch.tensor([2.0, 0.0])))
    # A new episode makes it look at once.
    torch.testing.assert_close(
        step([-1.0, 1.0], init=True), 0.5 * torch.tanh(torch.tensor([-1.0, 1.0]))
    )
    with pytest.raises(ValueError, match="gain must lie in"):
        pipeline.HumanProxyPolicy(actor, gain=0.0)
    with pytest.raises(ValueError, match="decision_every must be a positive int"):
        pipeline.HumanProxyPolicy(actor, decision_every=0)


def test_imitation_policy_is_rebuilt_with_tanh_between_layers_and_clipped(tmp_path):
    rng = np.random.default_rng(0)
    arrays = {
        "weight_0": rng.normal(size=(4, 3)).astype(np.float32),
        "bias_0": rng.normal(size=4).astype(np.float32),
        "weight_1": (3 * rng.normal(size=(2, 4))).astype(np.float32),
        "bias_1": rng.normal(size=2).astype(np.float32),
    }
    np.savez(tmp_path / "policy.npz", **arrays)
    policy = pipeline.imitation_policy(tmp_path / "policy.npz")
    obs = rng.normal(size=(5, 3)).astype(np.float32)
    hidden = np.tanh(obs @ arrays["weight_0"].T + arrays["bias_0"])
    expected = np.clip(hidden @ arrays["weight_1"].T + arrays["bias_1"], -1, 1)
    out = policy(TensorDict({"observation": torch.from_numpy(obs)}, batch_size=[5]))
    np.testing.assert_allclose(out.get("action").numpy(), expected, rtol=1e-5, atol=1e-6)
    np.savez(tmp_path / "empty.npz", other=np.zeros(1))
    with pytest.raises(ValueError, match="no weight_<i> arrays"):
        pipeline.imitation_policy(tmp_path / "empty.npz")


@pytest.mark.slow  # DDPG, two recordings and two GAIL trainings on MuJoCo, tiny budgets
def test_pipeline_labels_sources_and_alpha_picks_its_data(tmp_path):
    budget = pipeline.Budget(
        expert_steps=300,
        expert_warmup=200,
        expert_hidden=[16, 16],
        demo_episodes=2,
        gail_steps=384,
        frames_per_batch=128,
        eval_episodes=2,
        episode_steps=100,
        alphas=[0.0, 1.0],
    )
    actor = pipeline.train_expert(budget, tmp_path / "expert")
    assert (tmp_path / "expert" / "checkpoint.pt").is_file()
    expert = pipeline.record_rl_expert(actor, budget, tmp_path / "rl", policy_id="ddpg-test")
    proxy = pipeline.record_human_proxy(actor, budget, tmp_path / "hp", policy_id="ddpg-test")
    assert expert.source == "rl_expert" and proxy.source == "human_proxy"
    assert expert.env_id == pipeline.ENV_ID == "HalfCheetah-v5"
    assert expert.num_episodes == proxy.num_episodes == 2
    assert expert.episode_lengths == [100, 100]
    assert proxy.user_metadata["proxy"]["decision_every"] == 4
    # The proxy holds its action within each decision window; the expert does not.
    proxy_actions = proxy.episode(0).get("action")
    assert torch.equal(proxy_actions[1], proxy_actions[0])
    assert torch.equal(proxy_actions[3], proxy_actions[0])
    assert not torch.equal(proxy_actions[4], proxy_actions[3])
    expert_actions = expert.episode(0).get("action")
    assert not torch.equal(expert_actions[1], expert_actions[0])
    assert proxy_actions.abs().max() <= 1.0

    summary = pipeline.export_transitions(expert, tmp_path / "export" / "rl_expert.npz")
    exported = np.load(tmp_path / "export" / "rl_expert.npz")
    assert summary["source"] == "rl_expert" and summary["transitions"] == 200
    np.testing.assert_array_equal(exported["acts"], expert.td.get("action").numpy())
    np.testing.assert_array_equal(exported["episode_starts"], [0, 100])
    assert exported["dones"].sum() == 2 and exported["dones"][99] and exported["dones"][199]
    check = pipeline.replay_check(tmp_path / "export" / "rl_expert.npz", 20)
    assert check["steps"] == 20 and check["max_obs_error"] < 0.1

    used = {}
    for alpha in budget.alphas:
        out = tmp_path / f"alpha_{alpha:g}"
        policy, seconds = pipeline.run_gail(budget, alpha, out, rl_expert=expert, human_proxy=proxy)
        assert seconds > 0
        used[alpha] = json.loads((out / "imitation.json").read_text())
        returns = pipeline.evaluate(policy, budget, seed=7)
        assert len(returns) == 2 and all(np.isfinite(returns))
    # alpha = 1 is GAIL on the RL expert alone, alpha = 0 on the human proxy alone.
    assert used[1.0]["sources"] == {"rl_expert": "rl_expert"}
    assert used[1.0]["datasets"] == {"rl_expert": str(tmp_path / "rl")}
    assert used[0.0]["sources"] == {"human": "human_proxy"}
    assert used[0.0]["datasets"] == {"human": str(tmp_path / "hp")}
    random_returns = pipeline.evaluate(None, budget, seed=7)
    assert random_returns == pipeline.evaluate(None, budget, seed=7)


def test_ours_and_imitation_on_the_same_data_run_side_by_side():
    bench = _bench_module()
    order = bench.task_order([0.0, 0.5, 1.0], ["rl_expert", "human_proxy"])
    assert order == [
        ("ours", 0.0),
        ("imitation", "human_proxy"),
        ("ours", 1.0),
        ("imitation", "rl_expert"),
        ("ours", 0.5),
    ]
    # In waves of two, every pair starts together.
    assert order[0:2] == [("ours", 0.0), ("imitation", "human_proxy")]
    assert order[2:4] == [("ours", 1.0), ("imitation", "rl_expert")]
    assert bench.task_order([0.5], []) == [("ours", 0.5)]
    assert bench.task_order([0.5], ["rl_expert"]) == [("ours", 0.5), ("imitation", "rl_expert")]


def test_compare_replays_reports_the_largest_differences(tmp_path):
    obs = np.zeros((4, 17))
    other = obs.copy()
    other[3, 2] = 0.25
    np.savez(tmp_path / "a.npz", obs=obs, rewards=np.zeros(4))
    np.savez(tmp_path / "b.npz", obs=other, rewards=np.array([0.0, 0.0, -0.5, 0.0]))
    full = pipeline.compare_replays(tmp_path / "a.npz", tmp_path / "b.npz")
    assert full == {"steps": 4, "max_obs_difference": 0.25, "max_reward_difference": 0.5}
    first = pipeline.compare_replays(tmp_path / "a.npz", tmp_path / "b.npz", 2)
    assert first == {"steps": 2, "max_obs_difference": 0.0, "max_reward_difference": 0.0}
    np.savez(tmp_path / "c.npz", obs=obs[:3], rewards=np.zeros(3))
    with pytest.raises(ValueError, match="differ in length"):
        pipeline.compare_replays(tmp_path / "a.npz", tmp_path / "c.npz")


@pytest.mark.slow
def test_quick_mode_without_imitation_says_the_cpu_ratio_is_missing(tmp_path, capsys):
    bench = _bench_module()
    code = bench.main(["--quick", "--alphas", "1", "--imitation-venv", str(tmp_path / "missing")])
    assert code == 0
    out = capsys.readouterr().out
    figures = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
    cpu = [item for item in figures if item["metric"] == "gail_cpu_seconds_alpha1"]
    assert len(cpu) == 1 and cpu[0]["value"] > 0
    assert cpu[0]["ratio"] is None and cpu[0]["baseline_value"] is None
    assert "imitation venv missing" in cpu[0]["baseline"]
    assert "NO RATIO against imitation" in out
