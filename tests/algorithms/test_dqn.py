"""The DQN teacher: config, replay buffer, training with greedy evaluations, resume, loading."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.algorithms.dqn import DQNConfig, ReplayMemory
from tests.algorithms.replay_batches import replay_batch

_KEYS = [
    "observation",
    "action",
    *(("next", key) for key in ("observation", "reward", "done", "terminated", "truncated")),
]


def _batch(rewards: list[list[float]], done_at: tuple[int, int] | None = None) -> TensorDict:
    """A collected batch [num_envs, T]: observation t, next observation t + 1."""
    reward = torch.tensor(rewards).unsqueeze(-1)
    envs, steps = reward.shape[:2]
    observation = torch.arange(steps, dtype=torch.float32).expand(envs, steps).clone()
    done = torch.zeros(envs, steps, 1, dtype=torch.bool)
    if done_at is not None:
        done[done_at] = True
    return TensorDict(
        {
            "observation": observation,
            "action": torch.zeros(envs, steps, dtype=torch.int64),
            "next": {
                "observation": observation + 1,
                "reward": reward,
                "done": done,
                "terminated": done.clone(),
                "truncated": torch.zeros_like(done),
            },
        },
        [envs, steps],
    )


def _memory(**kwargs) -> ReplayMemory:
    return ReplayMemory(DQNConfig(buffer_size=64, batch_size=256, **kwargs), _KEYS)


def test_reward_clip_clips_what_the_learner_samples_and_leaves_the_batch_real():
    memory = _memory(reward_clip=1.0)
    batch = _batch([[100.0, 20.0, 0.0, -5.0, 0.5]])
    memory.extend(batch)
    sample = memory.sample()
    real = torch.tensor([100.0, 20.0, 0.0, -5.0, 0.5])
    expected = real.clamp(-1, 1)[sample["observation"].long()]
    torch.testing.assert_close(sample["next", "reward"].reshape(-1), expected)
    # The batch the score hook reads keeps the game's rewards.
    torch.testing.assert_close(batch["next", "reward"].reshape(-1), real)


def test_without_reward_clip_the_learner_sees_the_real_rewards():
    memory = _memory()
    memory.extend(_batch([[100.0, 20.0]]))
    assert set(memory.sample()["next", "reward"].reshape(-1).tolist()) <= {100.0, 20.0}


def test_reward_scale_scales_what_the_learner_samples_and_leaves_the_batch_real():
    memory = _memory(reward_scale=0.05)
    real = torch.tensor([100.0, 20.0, 0.0, -5.0, 0.5])
    batch = _batch([real.tolist()])
    memory.extend(batch)
    sample = memory.sample()
    # 100 and 20 become 5 and 1: the game's ratio between them is kept, as clipping does not.
    expected = torch.tensor([5.0, 1.0, 0.0, -0.25, 0.025])[sample["observation"].long()]
    torch.testing.assert_close(sample["next", "reward"].reshape(-1), expected)
    torch.testing.assert_close(batch["next", "reward"].reshape(-1), real)


def test_n_step_targets_sum_scaled_rewards():
    memory = _memory(n_steps=3, gamma=0.5, reward_scale=0.05)
    memory.extend(_batch([[20.0, 100.0, 0.0, 20.0, 0.0, 0.0]]))
    stored = memory.buffer.storage[: len(memory)]
    steps = stored["observation"].tolist()
    by_step = dict(zip(steps, stored["next", "reward"].reshape(-1).tolist(), strict=True))
    # Step 0: 1 + 0.5 * 5 + 0.25 * 0; step 1: 5 + 0 + 0.25 * 1; step 2: 0 + 0.5 * 1 + 0.
    assert by_step == pytest.approx({0.0: 3.5, 1.0: 5.25, 2.0: 0.5})


def test_n_step_targets_sum_clipped_rewards_and_carry_games_over_batches():
    memory = _memory(n_steps=3, gamma=0.5, reward_clip=1.0)
    # Game 0 ends at step 2; game 1 runs on. The first batch keeps its last 3 steps back.
    memory.extend(_batch([[5.0, 1.0, 1.0, 1.0, 1.0], [1.0, 0.0, 0.0, 1.0, 1.0]], done_at=(0, 2)))
    assert len(memory) == 2 * 2
    memory.extend(_batch([[1.0, 1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0, 1.0]]))
    stored = memory.buffer.storage[: len(memory)]
    # Each game's last 3 steps of the first batch are completed by the second.
    assert len(memory) == 2 * (2 + 5)
    by_key = {
        (int(step), round(float(r), 4), int(n), float(nxt))
        for step, r, n, nxt in zip(
            stored["observation"].tolist(),
            stored["next", "reward"].reshape(-1).tolist(),
            stored["steps_to_next_obs"].reshape(-1).tolist(),
            stored["next", "observation"].reshape(-1).tolist(),
            strict=True,
        )
    }
    # Game 0, step 0: 1 + 0.5 * 1 + 0.25 * 1 (5 clipped to 1), then the episode's end at step 2.
    assert (0, 1.75, 3, 3.0) in by_key
    assert (1, 1.5, 2, 3.0) in by_key
    # Game 1, step 0: 1 + 0 + 0; step 2: 0 + 0.5 * 1 + 0.25 * 1.
    assert (0, 1.0, 3, 3.0) in by_key
    assert (2, 0.75, 3, 5.0) in by_key
    # Step 4 of the first batch, completed by two steps of the next (whose steps count from 0).
    assert (4, 1.75, 3, 2.0) in by_key


def test_memory_refuses_a_flat_batch():
    with pytest.raises(ValueError, match=r"batch \[num_envs, T\]"):
        _memory().extend(_batch([[0.0, 1.0]]).reshape(-1))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"n_steps": 0}, "dqn.n_steps must be an int >= 1"),
    ],
)
def test_bad_replay_options_are_refused_naming_the_key(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DQNConfig(**kwargs)


def test_bad_reward_clip_is_refused_naming_the_key():
    with pytest.raises(ValueError, match="dqn.reward_clip must be >= 0"):
        DQNConfig(reward_clip=-1.0)


@pytest.mark.parametrize("scale", [0.0, -0.05, float("inf"), float("nan")])
def test_bad_reward_scale_is_refused_naming_the_value(scale):
    with pytest.raises(ValueError, match=rf"dqn.reward_scale must be a finite number > 0.*{scale}"):
        DQNConfig(reward_scale=scale)


def test_reward_scale_and_reward_clip_together_are_refused_naming_both():
    with pytest.raises(ValueError, match=r"dqn.reward_scale=0.05 and dqn.reward_clip=1.0"):
        DQNConfig(reward_scale=0.05, reward_clip=1.0)
    # Either alone is fine; 1 is no scaling.
    DQNConfig(reward_scale=0.05)
    DQNConfig(reward_scale=1.0, reward_clip=1.0)


def test_a_profile_refuses_reward_scale_with_reward_clip_when_it_loads():
    from hybrid_torchrl.experiments.config import load_config

    with pytest.raises(ValueError, match=r"dqn.reward_scale=0.5 and dqn.reward_clip=1.0"):
        load_config("gopher", "paper", ["dqn.reward_scale=0.5"])
    with pytest.raises(ValueError, match=r"dqn.reward_scale must be a finite number > 0.*-1"):
        load_config("gopher", "paper", ["dqn.reward_clip=0", "dqn.reward_scale=-1"])
    config = load_config("gopher", "paper", ["dqn.reward_clip=0", "dqn.reward_scale=0.05"])
    assert (config.dqn.reward_clip, config.dqn.reward_scale) == (0.0, 0.05)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"loss_function": "huber"}, "dqn.loss_function must be one of"),
        ({"cnn": "resnet"}, "dqn.cnn must be one of"),
    ],
)
def test_bad_loss_or_network_is_refused_naming_the_key(kwargs, message):
    with pytest.raises(ValueError, match=message):
        DQNConfig(**kwargs)


def _make_state_env(num_envs, seed, device="cpu"):
    from hybrid_torchrl.envs.atari import make_gopher_env

    # 100-step episodes: longer than a collected batch (64 steps per game).
    return make_gopher_env(
        num_envs,
        seed=seed,
        compact_state=True,
        terminal_on_life_loss=True,
        max_episode_steps=100,
        device=device,
    )


def _make_long_state_env(num_envs, seed, device="cpu"):
    from hybrid_torchrl.envs.atari import make_gopher_env

    # Whole games: random play fills holes within a few hundred steps.
    return make_gopher_env(num_envs, seed=seed, compact_state=True, device=device)


def _state_teacher_config(**overrides) -> DQNConfig:
    settings = {
        "batch_size": 16,
        "update_every": 16,
        "buffer_size": 2048,
        "learning_starts": 256,
        "num_envs": 2,
        "frames_per_batch": 128,
        "eps_frames": 512,
        "hidden": [32],
        "obs_key": "state",
        "loss_function": "smooth_l1",
        "double_dqn": True,
        "reward_clip": 1.0,
        "checkpoint_every": 256,
        "eval_every": 512,
        "eval_episodes": 2,
    }
    return DQNConfig(**{**settings, **overrides})


def test_the_training_loop_stores_scaled_rewards_and_scores_real_ones(tmp_path, monkeypatch):
    pytest.importorskip("ale_py")
    from hybrid_torchrl.algorithms.dqn import train_dqn

    seen = []
    extend = ReplayMemory.extend

    def recording_extend(self, batch):
        before = len(self)
        extend(self, batch)
        stored = self.buffer.storage[before : len(self)]["next", "reward"].reshape(-1)
        seen.append((batch["next", "reward"].reshape(-1).clone(), stored.clone()))

    monkeypatch.setattr(ReplayMemory, "extend", recording_extend)
    # Random play only (learning starts after the run): what the collector gives the memory.
    config = _state_teacher_config(
        total_frames=1024, learning_starts=1024, reward_clip=0.0, reward_scale=0.05, eval_every=0
    )
    train_dqn(_make_long_state_env, config, tmp_path, progress=False)
    real = torch.cat([batch for batch, _ in seen])
    stored = torch.cat([kept for _, kept in seen])
    # One-step transitions: the buffer holds the batch's rewards, in order, times 1/20, and the
    # batch that scores and the score hook read keeps the game's 20s and 100s.
    torch.testing.assert_close(stored, real * 0.05)
    assert set(real.unique().tolist()) <= {0.0, 20.0, 100.0, 120.0}
    assert real.max() >= 20.0


def test_state_teacher_trains_checkpoints_and_resumes(tmp_path):
    pytest.importorskip("ale_py")
    from hybrid_torchrl.algorithms.dqn import load_dqn, train_dqn
    from hybrid_torchrl.trainers.checkpoint import load_checkpoint

    make_env, config = _make_state_env, _state_teacher_config
    train_dqn(make_env, config(total_frames=512), tmp_path, progress=False)
    first = load_checkpoint(tmp_path / "checkpoint.pt")
    # Updates start with the batch that reaches learning_starts: 3 batches of 128 frames, 8 each.
    assert (first["frames"], first["updates"]) == (512, 24)
    # The same folder with a larger budget goes on from the checkpoint instead of restarting.
    from torchrl.record.loggers import CSVLogger

    logger = CSVLogger("dqn", log_dir=str(tmp_path / "logs"))
    actor = train_dqn(make_env, config(total_frames=1024), tmp_path, progress=False, logger=logger)
    # Episodes span two batches: torchrl's RewardSum still scores them.
    scores = (tmp_path / "logs" / "dqn" / "scalars" / "train" / "score" / "count.csv").read_text()
    assert sum(float(line.split(",")[1]) for line in scores.splitlines()) >= 1
    second = load_checkpoint(tmp_path / "checkpoint.pt")
    assert (second["frames"], second["updates"]) == (1024, 24 + 4 * 8)
    assert actor.in_keys == ["state"]
    # Greedy evaluations at 512 frames (before the resume) and 1024; the best one is the teacher.
    evaluations = json.loads((tmp_path / "evaluations.json").read_text())
    assert [frames for frames, _ in evaluations["evaluations"]] == [512, 1024]
    best = max(evaluations["evaluations"], key=lambda e: e[1])
    assert evaluations["best"] == {"frames": best[0], "score": best[1]}
    teacher = torch.load(tmp_path / "teacher.pt", weights_only=True)
    assert torch.equal(
        teacher["module.0.module.net.net.0.weight"],
        second["selection"]["best"]["weights"]["module.0.module.net.net.0.weight"],
    )
    # The teacher loads back from its folder (config.json) in eval mode, with the best weights.
    env = make_env(1, 0)
    loaded = load_dqn(env, tmp_path)
    assert not loaded.training
    for name, value in loaded.state_dict().items():
        assert torch.equal(value, teacher[name])
    env.close()
    # Score steps are frame counts of the whole run, past the resumed checkpoint's 512.
    steps = [int(line.split(",")[0]) for line in scores.splitlines()]
    assert min(steps) > 512 and max(steps) <= 1024


def test_n_step_dueling_teacher_trains_and_loads_back(tmp_path):
    pytest.importorskip("ale_py")
    from hybrid_torchrl.algorithms.dqn import load_dqn, train_dqn

    make_env = _make_state_env
    config = _state_teacher_config(
        total_frames=512, hidden=[32, 16], dueling=True, n_steps=3, eval_every=0
    )
    actor = train_dqn(make_env, config, tmp_path, progress=False)
    env = make_env(2, seed=5)
    loaded = load_dqn(env, tmp_path)
    td = env.reset()
    torch.testing.assert_close(
        loaded(td.clone())["action_value"], actor(td.clone())["action_value"]
    )
    assert json.loads((tmp_path / "config.json").read_text())["n_steps"] == 3
    env.close()


def _loss_pair(double_dqn: bool, dueling: bool, loss_function: str):
    """A QValueActor on a 6-number state, torchrl's DQNLoss on it and TensorDQNLoss beside it."""
    from torchrl.data import Categorical, Composite, Unbounded
    from torchrl.objectives import DQNLoss

    from hybrid_torchrl.algorithms.dqn import TensorDQNLoss
    from hybrid_torchrl.modules import make_q_network

    class _Specs:
        batch_dims = 0
        observation_spec = Composite(state=Unbounded(shape=(6,)))
        action_spec = action_spec_unbatched = Categorical(4)

    torch.manual_seed(0)
    actor = make_q_network(_Specs(), obs_key="state", hidden=[16, 16], dueling=dueling)
    loss = DQNLoss(actor, loss_function=loss_function, delay_value=True, double_dqn=double_dqn)
    loss.make_value_estimator(gamma=0.9)
    # A target that differs from the online network, so that Double DQN's choice matters.
    for target in loss.target_value_network_params.values(True, True):
        target.data.add_(torch.randn_like(target) * 0.5)
    tensor_loss = TensorDQNLoss(
        loss,
        actor,
        obs_key="state",
        gamma=0.9,
        loss_function=loss_function,
        double_dqn=double_dqn,
    )
    return loss, tensor_loss


def _replay_batch(size: int, n_step: bool) -> TensorDict:
    return replay_batch(torch.randint(0, 4, (size,)), obs_key="state", n_step=n_step)


@pytest.mark.parametrize("double_dqn", [False, True])
@pytest.mark.parametrize("n_step", [False, True])
@pytest.mark.parametrize(
    ("dueling", "loss_function"), [(False, "l2"), (True, "smooth_l1"), (False, "l1")]
)
def test_tensor_loss_is_torchrls_dqn_loss_value_and_gradient(
    double_dqn, n_step, dueling, loss_function
):
    loss, tensor_loss = _loss_pair(double_dqn, dueling, loss_function)
    batch = _replay_batch(64, n_step)
    expected = loss(batch.clone())["loss"]
    expected_grads = torch.autograd.grad(expected, list(loss.parameters()))
    value = tensor_loss(*tensor_loss.batch_tensors(batch))
    grads = torch.autograd.grad(value, list(loss.parameters()))
    torch.testing.assert_close(value, expected)
    for grad, expected_grad in zip(grads, expected_grads, strict=True):
        torch.testing.assert_close(grad, expected_grad)


def test_tensor_loss_follows_the_hard_update_of_the_target():
    from torchrl.objectives import HardUpdate

    loss, tensor_loss = _loss_pair(True, True, "smooth_l1")
    batch = _replay_batch(32, True)
    before = tensor_loss(*tensor_loss.batch_tensors(batch))
    HardUpdate(loss, value_network_update_interval=1).step()
    after = tensor_loss(*tensor_loss.batch_tensors(batch))
    assert not torch.allclose(before, after)
    torch.testing.assert_close(after, loss(batch.clone())["loss"])


def test_memory_draws_several_minibatches_at_once():
    memory = _memory()
    memory.extend(_batch([[float(i) for i in range(40)]]))
    draw = memory.sample(5)
    assert draw.shape == torch.Size([5, 256])
    # Each is a stored transition: the reward of step t is t.
    torch.testing.assert_close(draw["next", "reward"].squeeze(-1), draw["observation"])
    assert memory.sample().shape == torch.Size([256])


@pytest.mark.parametrize("batches", [[1], [7, 300], [1024] * 5, [50, 2000]])
def test_anneal_epsilon_is_egreedys_step_in_one_op(batches):
    from torchrl.data import Categorical
    from torchrl.modules import EGreedyModule

    from hybrid_torchrl.algorithms.dqn import anneal_epsilon

    looped, direct = (
        EGreedyModule(Categorical(4), eps_init=1.0, eps_end=0.02, annealing_num_steps=2500)
        for _ in range(2)
    )
    done = 0
    for frames in batches:
        looped.step(frames)
        anneal_epsilon(direct, frames)
        done += frames
        # The linear schedule, exactly; torchrl's loop drifts from it by float32 rounding, a
        # little at each of its subtractions.
        exact = max(0.02, 1.0 - 0.98 * done / 2500)
        assert direct.eps.item() == pytest.approx(exact, abs=1e-6)
        assert looped.eps.item() == pytest.approx(exact, abs=1e-4)
    # Past the schedule's end epsilon stays at eps_end.
    anneal_epsilon(direct, 10_000)
    assert direct.eps.item() == pytest.approx(0.02)


def test_the_teachers_optimizer_is_fused_adam(tmp_path):
    pytest.importorskip("ale_py")
    from hybrid_torchrl.algorithms.dqn import train_dqn
    from hybrid_torchrl.trainers.checkpoint import load_checkpoint

    train_dqn(_make_state_env, _state_teacher_config(total_frames=384), tmp_path, progress=False)
    groups = load_checkpoint(tmp_path / "checkpoint.pt")["optimizer"]["param_groups"]
    assert [group["fused"] for group in groups] == [True]
