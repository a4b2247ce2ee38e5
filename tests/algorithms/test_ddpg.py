"""DDPG teacher trainer on gymnasium's Pendulum-v1: learning, resuming, loading, bad input."""

from __future__ import annotations

import json
import math
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import TensorDictReplayBuffer
from torchrl.envs import Compose, DoubleToFloat, EnvBase, GymWrapper, TransformedEnv
from torchrl.envs.transforms import ActionScaling

from hybrid_torchrl.algorithms.common import check_continuous_env
from hybrid_torchrl.algorithms.ddpg import DDPGConfig, _make_exploration, load_ddpg, train_ddpg
from hybrid_torchrl.algorithms.selection import VALIDATION_SEED_OFFSET, greedy_return
from hybrid_torchrl.collectors import CollectorConfig
from hybrid_torchrl.modules import deterministic_policy, make_ddpg_actor
from hybrid_torchrl.trainers.checkpoint import load_checkpoint
from tests.algorithms.replay_batches import replay_batch


@pytest.fixture(autouse=True)
def _one_thread():
    # Small networks on a shared 2-core machine: OpenMP threads only contend.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def make_pendulum(
    num_envs: int, seed: int, device: str | torch.device = "cpu", *, scale: bool = True
) -> EnvBase:
    """Pendulum-v1 as ``num_envs`` synchronous copies; torque [-2, 2] rescaled to [-1, 1]."""
    vector = gym.make_vec(
        "Pendulum-v1",
        num_envs=num_envs,
        vectorization_mode="sync",
        # torchrl's GymWrapper accepts same-step autoreset; the final observation stays in
        # ("next", "observation").
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
    )
    transforms = Compose(DoubleToFloat(), *([ActionScaling()] if scale else []))
    env = GymWrapper(vector, device=device)
    # torchrl wraps a vector env in a TransformedEnv of its own: extend that one.
    env = (
        env.append_transform(transforms)
        if isinstance(env, TransformedEnv)
        else (TransformedEnv(env, transforms))
    )
    env.set_seed(seed)
    return env


class RecordingLogger:
    """A torchrl-logger stand-in that keeps every scalar in memory."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, int]] = []

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        self.rows.append((name, float(value), int(step)))

    def values(self, name: str) -> list[tuple[int, float]]:
        return [(step, value) for key, value, step in self.rows if key == name]


class Interrupt(RuntimeError):
    """Raised from a callback to stop a run in the middle, like a kill."""


def small_config(**overrides) -> DDPGConfig:
    values = dict(
        total_frames=400,
        num_envs=2,
        rollout_steps=20,
        epoch_cycles=2,
        train_steps=4,
        batch_size=16,
        warmup_frames=40,
        buffer_size=1_000,
        actor_hidden=[16],
        critic_hidden=[16],
    )
    values.update(overrides)
    return DDPGConfig(**values)


def evaluate(actor, episodes: int, seed: int) -> float:
    """Mean return of the deterministic actor over ``episodes`` full Pendulum episodes."""
    env = make_pendulum(episodes, seed)
    with torch.no_grad():
        rollout = env.rollout(200, deterministic_policy(actor), break_when_any_done=False)
    env.close()
    return float(rollout.get(("next", "reward")).sum() / episodes)


def test_defaults_are_table_iii() -> None:
    config = DDPGConfig()
    assert config.total_frames == 10_000_000
    assert (config.critic_lr, config.actor_lr) == (1e-4, 1e-3)
    assert (config.epoch_cycles, config.train_steps, config.rollout_steps) == (20, 50, 100)
    assert config.buffer_size == 1_000_000
    assert config.gamma == 0.99
    assert config.tau == 0.01
    by_epochs = DDPGConfig(total_frames=None, epochs=100, num_envs=2)
    assert by_epochs.run_frames == 100 * 20 * 100 * 2


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"tau": 10.0}, "tau"),
        ({"gamma": 0.0}, "gamma"),
        ({"critic_lr": 0.0}, "critic_lr"),
        ({"noise": "param"}, "noise"),
        ({"epochs": 100}, "exactly one of total_frames and epochs"),
        ({"total_frames": None}, "exactly one of total_frames and epochs"),
        ({"rollout_steps": 0}, "rollout_steps"),
        ({"actor_hidden": []}, "actor_hidden"),
        ({"warmup_frames": -1}, "warmup_frames"),
        ({"eval_every": -1}, "eval_every >= 0"),
        ({"eval_episodes": 0}, "eval_episodes > 0"),
        ({"n_steps": 0}, "n_steps"),
        ({"noise_dt": 0.0}, "noise_dt"),
    ],
)
def test_config_rejects_bad_values(overrides, message) -> None:
    with pytest.raises(ValueError, match=message):
        small_config(**overrides)


@pytest.mark.parametrize("dt", [0.01, 1.0])
def test_ou_noise_steps_by_noise_dt(dt: float) -> None:
    # One OU step from 0 is sigma * sqrt(dt) * N(0, 1); the next adds the mean reversion.
    config = small_config(noise="ou", noise_sigma=0.2, noise_theta=0.15, noise_dt=dt)
    env = make_pendulum(1, 0)
    exploration = _make_exploration(config, env, torch.device("cpu"))
    env.close()
    torch.manual_seed(0)
    n = 20_000
    td = TensorDict(
        {"action": torch.zeros(n, 1), "is_init": torch.ones(n, 1, dtype=torch.bool)}, [n]
    )
    first = exploration(td)["action"].clone()
    td.set("is_init", torch.zeros(n, 1, dtype=torch.bool)).set("action", torch.zeros(n, 1))
    second = exploration(td)["action"]
    assert first.std().item() == pytest.approx(0.2 * math.sqrt(dt), rel=0.03)
    expected = first * (1 - 0.15 * dt)  # the mean reversion of the second step
    assert (second - expected).std().item() == pytest.approx(0.2 * math.sqrt(dt), rel=0.03)


def test_n_step_targets_enter_the_replay_buffer(tmp_path: Path, monkeypatch) -> None:
    # The buffer holds r_t + gamma r_t+1 + gamma^2 r_t+2 and the observation 3 steps on for
    # every step whose next 3 steps stay in one episode (Pendulum's episodes are 200 steps).
    stored: list[TensorDictBase] = []
    batches: list[TensorDictBase] = []
    extend = TensorDictReplayBuffer.extend

    def keep(self, data):
        stored.append(data.clone())
        return extend(self, data)

    monkeypatch.setattr(TensorDictReplayBuffer, "extend", keep)
    config = small_config(n_steps=3, gamma=0.9, num_envs=1, total_frames=60, warmup_frames=0)
    train_ddpg(
        make_pendulum,
        config,
        tmp_path,
        progress=False,
        on_batch=lambda b: batches.append(b.clone()),
    )
    steps = torch.cat([b.reshape(-1) for b in batches])  # one env: 60 consecutive steps
    transitions = torch.cat(stored)
    assert transitions.shape == (57,)  # the last 2 steps wait for the next batch
    reward = steps["next", "reward"].reshape(-1)
    expected = reward[:-2] + 0.9 * reward[1:-1] + 0.81 * reward[2:]
    torch.testing.assert_close(transitions["next", "reward"].reshape(-1), expected[:57])
    torch.testing.assert_close(
        transitions["next", "observation"], steps["next", "observation"][2:59]
    )
    assert (transitions["steps_to_next_obs"] == 3).all()


def test_n_steps_needs_one_batch_of_the_same_envs(tmp_path: Path) -> None:
    backend = CollectorConfig(backend="multiprocess", num_workers=2, sync=False)
    with pytest.raises(ValueError, match="n_steps=3 needs every batch from the same envs"):
        train_ddpg(
            make_pendulum, small_config(n_steps=3), tmp_path, progress=False, collector=backend
        )


def test_env_without_unit_action_range_is_refused(tmp_path: Path) -> None:
    env = make_pendulum(1, 0, scale=False)
    with pytest.raises(ValueError, match=r"\[-1, 1\].*ActionScaling"):
        check_continuous_env(env)
    env.close()
    with pytest.raises(ValueError, match="ActionScaling"):
        train_ddpg(
            lambda n, s, d: make_pendulum(n, s, d, scale=False),
            small_config(),
            tmp_path,
            progress=False,
        )
    assert not (tmp_path / "checkpoint.pt").exists()


def test_interrupted_run_resumes_where_its_checkpoint_stopped(tmp_path: Path) -> None:
    config = small_config()
    per_batch = config.frames_per_cycle  # 40 frames; a checkpoint every 2 batches
    seen: list[int] = []

    def stop_after_five(batch: TensorDictBase) -> None:
        seen.append(batch.numel())
        if len(seen) == 5:
            raise Interrupt

    with pytest.raises(Interrupt):
        train_ddpg(
            make_pendulum, config, tmp_path, seed=3, progress=False, on_batch=stop_after_five
        )
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    # Batches 2 and 4 closed an epoch; batch 5 never finished.
    assert state["frames"] == 4 * per_batch
    assert state["updates"] > 0
    assert not (tmp_path / "actor.pt").exists()

    resumed: list[int] = []
    logger = RecordingLogger()
    actor = train_ddpg(
        make_pendulum,
        config,
        tmp_path,
        seed=3,
        logger=logger,
        progress=False,
        on_batch=lambda batch: resumed.append(batch.numel()),
    )
    # Only the missing frames are collected, and logging continues past the checkpoint.
    assert sum(resumed) == config.run_frames - 4 * per_batch
    steps = [step for _, _, step in logger.rows]
    assert min(steps) > 4 * per_batch
    assert max(steps) == config.run_frames
    final = load_checkpoint(tmp_path / "checkpoint.pt")
    assert final["frames"] == config.run_frames
    assert final["updates"] > state["updates"]

    # A finished run loads its weights and trains no further; a longer run extends it.
    again = train_ddpg(make_pendulum, config, tmp_path, seed=3, progress=False)
    for name, value in actor.state_dict().items():
        torch.testing.assert_close(again.state_dict()[name], value)
    longer: list[int] = []
    train_ddpg(
        make_pendulum,
        small_config(total_frames=480),
        tmp_path,
        seed=3,
        progress=False,
        on_batch=lambda batch: longer.append(batch.numel()),
    )
    assert sum(longer) == 80
    assert load_checkpoint(tmp_path / "checkpoint.pt")["frames"] == 480


def test_validation_keeps_the_best_actor_and_resumes_with_its_evaluations(tmp_path: Path) -> None:
    config = small_config(eval_every=120, eval_episodes=1)
    batches: list[int] = []

    def stop_after_five(batch: TensorDictBase) -> None:
        batches.append(batch.numel())
        if len(batches) == 5:
            raise Interrupt

    with pytest.raises(Interrupt):
        train_ddpg(
            make_pendulum, config, tmp_path, seed=3, progress=False, on_batch=stop_after_five
        )
    # The validation after batch 3 (120 frames) is in the checkpoint written at 160.
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["frames"] == 160 and [f for f, _ in state["selection"]["scores"]] == [120]

    logger = RecordingLogger()
    train_ddpg(make_pendulum, config, tmp_path, seed=3, progress=False, logger=logger)
    evaluations = json.loads((tmp_path / "evaluations.json").read_text())
    assert [frames for frames, _ in evaluations["evaluations"]] == [120, 240, 360, 400]
    assert [step for step, _ in logger.values("train/greedy_score")] == [240, 360, 400]
    best = max(evaluations["evaluations"], key=lambda e: e[1])
    assert evaluations["best"] == {"frames": best[0], "score": best[1]}
    # The teacher is the best actor evaluated, and its score is what it drives on those seeds.
    teacher = torch.load(tmp_path / "actor.pt", weights_only=True)
    final = load_checkpoint(tmp_path / "checkpoint.pt")
    for name, value in final["selection"]["best"]["weights"].items():
        assert torch.equal(teacher[name], value)
    env = make_pendulum(1, 0)
    actor = load_ddpg(env, tmp_path)
    env.close()
    replayed = greedy_return(make_pendulum, actor, 1, seed=3 + VALIDATION_SEED_OFFSET)
    assert replayed == pytest.approx(best[1], rel=1e-5)


def test_checkpoint_holds_the_trained_actor_and_loads_back(tmp_path: Path) -> None:
    config = small_config(total_frames=160, noise="ou")
    actor = train_ddpg(make_pendulum, config, tmp_path, seed=0, progress=False)
    saved = load_checkpoint(tmp_path / "checkpoint.pt")["loss"]
    actor_keys = [k for k in saved if k.startswith("actor_network_params.")]
    assert actor_keys
    flat = dict(actor.named_parameters())
    for key in actor_keys:
        name = key.removeprefix("actor_network_params.")
        torch.testing.assert_close(saved[key], flat[name].detach())
    # The target actor trails the actor (soft updates), so it is not a copy of it.
    target = [
        saved[k.replace("actor_network_params", "target_actor_network_params")] for k in actor_keys
    ]
    assert any(not torch.equal(t, saved[k]) for t, k in zip(target, actor_keys, strict=True))
    fresh = make_ddpg_actor(3, 1, config.actor_hidden)
    assert any(not torch.equal(p, flat[n].detach()) for n, p in fresh.named_parameters()), (
        "training left the actor at its initial weights"
    )

    env = make_pendulum(1, 0)
    loaded = load_ddpg(env, tmp_path)  # config read from config.json
    observation = torch.randn(5, 3)
    td = env.reset().expand(5).clone().set("observation", observation)
    with torch.no_grad():
        torch.testing.assert_close(loaded(td.clone())["action"], actor(td.clone())["action"])
    assert json.loads((tmp_path / "config.json").read_text())["total_frames"] == 160
    env.close()


def test_load_ddpg_reports_missing_and_mismatched_weights(tmp_path: Path) -> None:
    env = make_pendulum(1, 0)
    with pytest.raises(FileNotFoundError, match="actor.pt"):
        load_ddpg(env, tmp_path, small_config())
    torch.save(make_ddpg_actor(5, 2, [16]).state_dict(), tmp_path / "actor.pt")
    with pytest.raises(ValueError, match="observation size 3"):
        load_ddpg(env, tmp_path, small_config())
    env.close()


@pytest.mark.slow
def test_config_json_round_trips_and_unknown_keys_are_refused(tmp_path: Path) -> None:
    from hybrid_torchrl.algorithms.common import read_config, write_config

    config = small_config(noise="gaussian", actor_hidden=[8, 4])
    write_config(tmp_path, config)
    assert read_config(DDPGConfig, tmp_path) == config
    values = json.loads((tmp_path / "config.json").read_text())
    (tmp_path / "config.json").write_text(json.dumps({**values, "lr": 1e-3, "tua": 0.1}))
    with pytest.raises(ValueError, match=r"unknown DDPGConfig keys \['lr', 'tua'\]"):
        read_config(DDPGConfig, tmp_path)


def test_worker_backends_need_an_equal_share_of_the_envs(tmp_path: Path) -> None:
    backend = CollectorConfig(backend="multiprocess", num_workers=3)
    with pytest.raises(ValueError, match=r"num_envs \(2\) must be a multiple of collector"):
        train_ddpg(make_pendulum, small_config(), tmp_path, progress=False, collector=backend)


def test_collector_backend_reaches_make_collector(tmp_path: Path, monkeypatch) -> None:
    import hybrid_torchrl.algorithms.loop as loop

    calls: list[dict] = []
    real = loop.make_collector

    def spy(source, policy, **kwargs):
        calls.append({"source": source, **kwargs})
        # Collect in this process whatever the backend: the test checks what was asked for.
        kwargs.update(backend="single", num_workers=1)
        return real(source() if callable(source) else source, policy, **kwargs)

    monkeypatch.setattr(loop, "make_collector", spy)
    config = small_config(total_frames=80)
    backend = CollectorConfig(backend="ray", num_workers=2, sync=False)
    train_ddpg(make_pendulum, config, tmp_path, seed=7, progress=False, collector=backend)
    (call,) = calls
    assert (call["backend"], call["num_workers"], call["sync"]) == ("ray", 2, False)
    assert (call["frames_per_batch"], call["total_frames"]) == (40, 80)
    assert call["trust_policy"] is True
    # Each worker builds its share of the envs from the factory, with the training transforms.
    env = call["source"]()
    assert env.batch_size == torch.Size([1])
    assert {"episode_reward", "is_init"} <= set(env.observation_spec.keys())
    env.close()


@pytest.mark.slow
def test_multiprocess_backend_trains_and_resumes(tmp_path: Path) -> None:
    config = small_config(total_frames=160)
    backend = CollectorConfig(backend="multiprocess", num_workers=2)
    seen: list[torch.Size] = []
    train_ddpg(
        make_pendulum,
        config,
        tmp_path,
        progress=False,
        collector=backend,
        on_batch=lambda batch: seen.append(batch.batch_size),
    )
    # [workers, envs per worker, steps]: 2 workers stepping one env each for a 20-step cycle.
    assert seen == [torch.Size([2, 1, 20])] * 4
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["frames"] == 160 and state["updates"] == 3 * config.train_steps
    assert (tmp_path / "actor.pt").is_file()


@pytest.mark.slow
def test_ddpg_learns_pendulum_within_5000_frames(tmp_path: Path) -> None:
    # Measured on this machine (seed 0): first episodes about -1470, the trained deterministic
    # actor better than -600; the margins below leave room for run-to-run noise.
    config = DDPGConfig(
        total_frames=5_000,
        num_envs=4,
        rollout_steps=25,
        epoch_cycles=10,
        train_steps=50,
        batch_size=64,
        warmup_frames=500,
        noise="gaussian",
        noise_sigma=0.2,
        actor_lr=1e-3,
        critic_lr=1e-3,
        tau=0.05,
        buffer_size=10_000,
    )
    logger = RecordingLogger()
    actor = train_ddpg(make_pendulum, config, tmp_path, seed=0, logger=logger, progress=False)
    scores = logger.values("train/score/mean")
    first = scores[0][1]
    last = scores[-1][1]
    trained = evaluate(actor, episodes=8, seed=1234)
    print(
        f"ddpg pendulum: first {first:.0f}, last training {last:.0f}, deterministic {trained:.0f}"
    )
    assert first < -1000, "the untrained actor already swings up: the test measures nothing"
    assert last > first + 400
    assert trained > first + 500
    assert all(math.isfinite(v) for _, v in logger.values("train/loss_value"))


def _ddpg_loss_pair():
    """torchrl's DDPGLoss on a 6-number observation and TensorDDPGLoss beside it, with targets
    that differ from the online networks (as they do after a few soft updates)."""
    from torchrl.objectives import DDPGLoss

    from hybrid_torchrl.algorithms.ddpg import TensorDDPGLoss
    from hybrid_torchrl.modules import make_ddpg_critic

    torch.manual_seed(0)
    actor = make_ddpg_actor(6, 2, [16, 16])
    critic = make_ddpg_critic(6, 2, [16, 16])
    loss = DDPGLoss(actor, critic, loss_function="l2", delay_actor=True, delay_value=True)
    loss.make_value_estimator(gamma=0.9)
    for params in (loss.target_actor_network_params, loss.target_value_network_params):
        for target in params.values(True, True):
            target.data.add_(torch.randn_like(target) * 0.5)
    return loss, TensorDDPGLoss(loss, gamma=0.9, loss_function="l2")


def _ddpg_batch(size: int, n_step: bool) -> TensorDict:
    return replay_batch(torch.rand(size, 2) * 2 - 1, obs_key="observation", n_step=n_step)


@pytest.mark.parametrize("n_step", [False, True])
def test_tensor_loss_is_torchrls_ddpg_loss_values_and_gradients(n_step):
    loss, tensor_loss = _ddpg_loss_pair()
    batch = _ddpg_batch(64, n_step)
    # With n_step, DDPGLoss's TD(0) estimator discounts by gamma ** steps_to_next_obs.
    expected = loss(batch.clone())
    params = list(loss.parameters())
    for index, key in enumerate(("loss_actor", "loss_value")):
        value = tensor_loss(*tensor_loss.batch_tensors(batch))[index]
        torch.testing.assert_close(value, expected[key])
        grads = torch.autograd.grad(value, params, allow_unused=True)
        expected_grads = torch.autograd.grad(
            expected[key], params, retain_graph=True, allow_unused=True
        )
        for grad, expected_grad in zip(grads, expected_grads, strict=True):
            # None where a loss does not reach a parameter: the actor loss never reaches the
            # critic, the value loss never the actor.
            assert (grad is None) == (expected_grad is None)
            if grad is not None:
                torch.testing.assert_close(grad, expected_grad)


def test_tensor_loss_follows_the_soft_update_of_the_targets():
    from torchrl.objectives import SoftUpdate

    loss, tensor_loss = _ddpg_loss_pair()
    batch = _ddpg_batch(32, False)
    before = tensor_loss(*tensor_loss.batch_tensors(batch))[1]
    SoftUpdate(loss, tau=0.5).step()
    after = tensor_loss(*tensor_loss.batch_tensors(batch))[1]
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, loss(batch.clone())["loss_value"])


def test_the_actor_loss_reaches_the_actor_only_and_the_value_loss_the_critic_only():
    loss, tensor_loss = _ddpg_loss_pair()
    loss_actor, loss_value = tensor_loss(*tensor_loss.batch_tensors(_ddpg_batch(16, False)))
    actor = list(loss.actor_network_params.values(True, True))
    critic = list(loss.value_network_params.values(True, True))
    assert all(
        g is None
        for g in torch.autograd.grad(loss_actor, critic, allow_unused=True, retain_graph=True)
    )
    assert all(g is not None for g in torch.autograd.grad(loss_actor, actor, allow_unused=True))
    assert all(
        g is None
        for g in torch.autograd.grad(loss_value, actor, allow_unused=True, retain_graph=True)
    )
    assert all(g is not None for g in torch.autograd.grad(loss_value, critic, allow_unused=True))


def test_update_cycle_clips_each_networks_gradient_norm_before_its_step():
    from torchrl.objectives import SoftUpdate

    from hybrid_torchrl.algorithms.ddpg import update_cycle

    loss, tensor_loss = _ddpg_loss_pair()
    updater = SoftUpdate(loss, tau=0.1)
    optimizers = [
        torch.optim.SGD(params.values(True, True), lr=1.0)
        for params in (loss.actor_network_params, loss.value_network_params)
    ]
    before = [p.detach().clone() for opt in optimizers for p in opt.param_groups[0]["params"]]
    draw = replay_batch(torch.rand(2 * 16, 2) * 2 - 1, obs_key="observation", n_step=False)
    update_cycle(tensor_loss, draw.reshape(2, 16), optimizers, updater, max_grad_norm=1e-3)
    # SGD with lr 1 moves each network by its clipped gradient: at most 1e-3 per step, 2 steps.
    after = [p.detach() for opt in optimizers for p in opt.param_groups[0]["params"]]
    start = 0
    for opt in optimizers:
        count = len(opt.param_groups[0]["params"])
        moved = torch.cat(
            [
                (a - b).flatten()
                for a, b in zip(
                    after[start : start + count], before[start : start + count], strict=True
                )
            ]
        )
        assert 0 < moved.norm() <= 2e-3 + 1e-6
        start += count
