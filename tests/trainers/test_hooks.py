"""Tests for ScoreHook and DiscriminatorAccuracyHook, alone and inside a real torchrl Trainer."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, InitTracker, RewardSum, SerialEnv, StepCounter, TransformedEnv
from torchrl.modules import MLP, EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, LossModule
from torchrl.record.loggers import CSVLogger
from torchrl.trainers import DefaultOptimizationStepper, Trainer

from hybrid_torchrl.trainers.hooks import DiscriminatorAccuracyHook, ScoreHook
from hybrid_torchrl.trainers.logging import make_logger

SCORE_KEYS = {"max", "min", "mean", "std", "count"}


def _stats(scores: list[float], prefix: str = "train/score") -> dict[str, float]:
    values = np.asarray(scores, dtype=np.float64)
    return {
        f"{prefix}/max": values.max(),
        f"{prefix}/min": values.min(),
        f"{prefix}/mean": values.mean(),
        f"{prefix}/std": values.std(),
        f"{prefix}/count": float(values.size),
    }


def _assert_stats_close(got: dict[str, float], expected: dict[str, float]) -> None:
    assert set(got) == set(expected)
    for key, value in expected.items():
        assert np.isclose(got[key], value, rtol=1e-6, atol=1e-9), (key, got[key], value)


def _scores_by_walking(
    reward: np.ndarray, done: np.ndarray, first_is_start: np.ndarray
) -> list[float]:
    """Brute-force reference: walk each row step by step, summing rewards of visible episodes."""
    scores = []
    for row_reward, row_done, start in zip(reward, done, first_is_start, strict=True):
        total, known = 0.0, bool(start)
        for r, d in zip(row_reward, row_done, strict=True):
            total += float(r)
            if d:
                if known:
                    scores.append(total)
                total, known = 0.0, True
    return scores


def _batch(
    reward: torch.Tensor, done: torch.Tensor, *, episode_reward: torch.Tensor | None = None
) -> TensorDict:
    shape = reward.shape
    nxt = {"reward": reward.unsqueeze(-1), "done": done.unsqueeze(-1)}
    if episode_reward is not None:
        nxt["episode_reward"] = episode_reward.unsqueeze(-1)
    return TensorDict({"next": nxt}, batch_size=shape)


def _running_sum(reward: torch.Tensor, done: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """What RewardSum writes: the running episode sum, reset after each done, plus an offset
    standing for rewards earned in an earlier batch."""
    out = torch.zeros_like(reward)
    flat_r, flat_d, flat_o = (
        reward.reshape(-1, reward.shape[-1]),
        done.reshape(-1, done.shape[-1]),
        offset.reshape(-1),
    )
    flat_out = out.view(-1, reward.shape[-1])
    for i in range(flat_r.shape[0]):
        total = float(flat_o[i])
        for t in range(flat_r.shape[1]):
            total += float(flat_r[i, t])
            flat_out[i, t] = total
            if flat_d[i, t]:
                total = 0.0
    return out


# ----------------------------------------------------------------------------- ScoreHook alone


def test_score_hook_reward_sum_1d_batch() -> None:
    reward = torch.tensor([1.0, 2.0, 0.5, 0.0, 3.0, 1.0, 4.0])
    done = torch.tensor([False, True, False, False, True, False, False])
    # The first episode started in an earlier batch and had earned 10 already.
    episode_reward = _running_sum(reward, done, torch.tensor(10.0))
    result = ScoreHook()(_batch(reward, done, episode_reward=episode_reward))
    _assert_stats_close(result, _stats([13.0, 3.5]))


def test_score_hook_reward_sum_2d_batch_matches_numpy() -> None:
    generator = torch.Generator().manual_seed(0)
    reward = torch.randn(3, 20, generator=generator)
    done = torch.rand(3, 20, generator=generator) < 0.2
    done[0, -1] = True
    offset = torch.randn(3, generator=generator)
    episode_reward = _running_sum(reward, done, offset)
    # Reference from plain numpy: the running sum on every done step.
    expected = episode_reward.numpy()[done.numpy()].tolist()
    assert len(expected) >= 3
    result = ScoreHook()(_batch(reward, done, episode_reward=episode_reward))
    _assert_stats_close(result, _stats(expected))
    assert result["train/score/std"] > 0


def test_score_hook_fallback_counts_only_whole_episodes() -> None:
    generator = torch.Generator().manual_seed(1)
    reward = torch.randn(4, 15, generator=generator)
    done = torch.rand(4, 15, generator=generator) < 0.25
    done[:, 4] = True
    step_count = torch.full((4, 15), 7, dtype=torch.long)
    # Row 0 starts an episode by StepCounter, row 2 by InitTracker, rows 1 and 3 carry over.
    step_count[0, 0] = 0
    is_init = torch.zeros(4, 15, dtype=torch.bool)
    is_init[2, 0] = True
    batch = _batch(reward, done)
    batch["step_count"] = step_count.unsqueeze(-1)
    batch["is_init"] = is_init.unsqueeze(-1)
    first_is_start = np.array([True, False, True, False])
    expected = _scores_by_walking(reward.numpy(), done.numpy(), first_is_start)
    scores = ScoreHook().episode_scores(batch)
    np.testing.assert_allclose(scores.numpy(), expected, rtol=1e-6)
    _assert_stats_close(ScoreHook()(batch), _stats(expected))

    # Without start markers the first episode of every row is unknown and must be dropped.
    bare = _batch(reward, done)
    expected_bare = _scores_by_walking(reward.numpy(), done.numpy(), np.zeros(4, dtype=bool))
    assert len(expected_bare) < len(expected)
    np.testing.assert_allclose(ScoreHook().episode_scores(bare).numpy(), expected_bare, rtol=1e-6)


def test_score_hook_no_completed_episode_logs_nothing(tmp_path: Path) -> None:
    logger = CSVLogger(exp_name="run", log_dir=str(tmp_path))
    hook = ScoreHook(logger=logger)
    reward = torch.ones(2, 6)
    done = torch.zeros(2, 6, dtype=torch.bool)
    assert hook(_batch(reward, done, episode_reward=reward.cumsum(-1))) == {}
    # Fallback with a done that closes an episode begun before the batch: still nothing.
    done[1, 3] = True
    assert hook(_batch(reward, done)) == {}
    assert hook(None) == {}
    assert not any((tmp_path / "run" / "scalars").rglob("*.csv"))


def test_score_hook_logs_to_own_logger_with_frame_steps(tmp_path: Path) -> None:
    logger = CSVLogger(exp_name="run", log_dir=str(tmp_path))
    hook = ScoreHook(logger=logger)
    reward = torch.tensor([1.0, 1.0, 1.0, 1.0])
    done = torch.tensor([False, True, False, True])
    batch = _batch(reward, done, episode_reward=_running_sum(reward, done, torch.tensor(0.0)))
    hook(batch)
    hook(batch, step=100)
    rows = _read_csv(tmp_path / "run" / "scalars" / "train" / "score" / "mean.csv")
    assert rows == [(4, 2.0), (100, 2.0)]
    assert hook.state_dict() == {"frames_seen": 8}
    restored = ScoreHook()
    restored.load_state_dict(hook.state_dict())
    assert restored.frames_seen == 8


def test_score_hook_ignores_masked_padding() -> None:
    reward = torch.tensor([[1.0, 2.0, 3.0, 9.0], [4.0, 5.0, 7.0, 7.0]])
    done = torch.tensor([[False, True, False, True], [True, False, False, True]])
    episode_reward = _running_sum(reward, done, torch.zeros(2))
    batch = _batch(reward, done, episode_reward=episode_reward)
    batch["collector", "mask"] = torch.tensor([[True, True, True, False], [True, True, True, True]])
    scores = ScoreHook().episode_scores(batch)
    np.testing.assert_allclose(scores.numpy(), [3.0, 4.0, 19.0])


def test_score_hook_custom_keys_and_prefix() -> None:
    batch = TensorDict(
        {"next": {"ret": torch.tensor([[2.0], [5.0]]), "end": torch.tensor([[True], [True]])}},
        batch_size=[2],
    )
    result = ScoreHook(
        episode_reward_key=("next", "ret"), done_key=("next", "end"), prefix="eval/score"
    )(batch)
    _assert_stats_close(result, _stats([2.0, 5.0], prefix="eval/score"))


def test_score_hook_rejects_bad_input() -> None:
    hook = ScoreHook()
    with pytest.raises(ValueError, match=r"\('next', 'done'\)"):
        hook(TensorDict({"next": {"reward": torch.zeros(3, 1)}}, batch_size=[3]))
    with pytest.raises(ValueError, match="episode_reward"):
        hook(TensorDict({"next": {"done": torch.zeros(3, 1, dtype=torch.bool)}}, batch_size=[3]))
    with pytest.raises(ValueError, match=r"shape \(3, 2\)"):
        hook(
            TensorDict(
                {
                    "next": {
                        "done": torch.zeros(3, 2, dtype=torch.bool),
                        "reward": torch.zeros(3, 1),
                    }
                },
                batch_size=[3],
            )
        )
    with pytest.raises(ValueError, match="batch_size=\\[\\]"):
        hook(TensorDict({"next": {"done": torch.zeros(1, dtype=torch.bool)}}, batch_size=[]))
    with pytest.raises(ValueError, match="TensorDict"):
        hook({"next": {}})
    with pytest.raises(ValueError, match="prefix"):
        ScoreHook(prefix="/")
    with pytest.raises(ValueError, match="frames_seen"):
        hook.load_state_dict({})


def _cartpole(num_envs: int | None = None) -> TransformedEnv:
    if num_envs is None:
        base = GymEnv("CartPole-v1")
    else:
        base = SerialEnv(num_envs, lambda: GymEnv("CartPole-v1"))
    env = TransformedEnv(base, RewardSum())
    env.append_transform(StepCounter())
    # EGreedyModule reads "is_init" to know when an episode starts.
    env.append_transform(InitTracker())
    return env


def test_score_hook_on_real_2d_rollout_agrees_with_fallback_and_episode_lengths() -> None:
    env = _cartpole(num_envs=2)
    env.set_seed(0)
    try:
        rollout = env.rollout(60, break_when_any_done=False)
    finally:
        env.close()
    assert rollout.batch_size == torch.Size([2, 60])
    with_sum = ScoreHook().episode_scores(rollout)
    # The rollout starts at a reset (step_count 0), so every finished episode is whole and the
    # fallback (rewards summed in the batch) must agree with RewardSum.
    without_sum = ScoreHook().episode_scores(rollout.exclude(("next", "episode_reward")))
    assert with_sum.numel() >= 2
    np.testing.assert_allclose(with_sum.numpy(), without_sum.numpy())
    # CartPole pays 1 per step, so a score is the episode's length.
    done = rollout["next", "done"].squeeze(-1)
    lengths = rollout["next", "step_count"].squeeze(-1)[done].double()
    np.testing.assert_allclose(with_sum.numpy(), lengths.numpy())


# ----------------------------------------------------------------- DiscriminatorAccuracyHook alone


def _gail_like_output(with_human: bool = True) -> TensorDict:
    values = {
        "loss_discriminator": 0.61,
        "loss_gp": 0.02,
        "loss_actor": 3.0,
        "disc_acc": 0.7,
        "disc_acc_policy": 0.8,
        "disc_acc_rl_expert": 0.65,
        "disc_mean_d_policy": 0.3,
        "disc_mean_d_rl_expert": 0.66,
        "disc_entropy": 0.59,
        "reward_mean": 1.2,
    }
    if with_human:
        values |= {"disc_acc_human": 0.55, "disc_mean_d_human": 0.52}
    return TensorDict({k: torch.tensor(v) for k, v in values.items()}, batch_size=[])


def test_disc_hook_maps_every_disc_key_and_the_disc_losses() -> None:
    loss_td = _gail_like_output()
    result = DiscriminatorAccuracyHook()(loss_td)
    expected_names = {
        "disc/loss_discriminator",
        "disc/loss_gp",
        "disc/acc",
        "disc/acc_policy",
        "disc/acc_rl_expert",
        "disc/acc_human",
        "disc/mean_d_policy",
        "disc/mean_d_rl_expert",
        "disc/mean_d_human",
        "disc/entropy",
    }
    assert set(result) == expected_names
    for name, value in result.items():
        source_key = name.removeprefix("disc/")
        source_key = source_key if source_key.startswith("loss") else f"disc_{source_key}"
        assert isinstance(value, float)
        assert value == pytest.approx(float(loss_td[source_key]))


def test_disc_hook_absent_sources_are_not_logged() -> None:
    result = DiscriminatorAccuracyHook()(_gail_like_output(with_human=False).exclude("loss_gp"))
    assert "disc/acc_human" not in result
    assert "disc/mean_d_human" not in result
    assert "disc/loss_gp" not in result
    assert result["disc/acc_policy"] == pytest.approx(0.8)
    assert DiscriminatorAccuracyHook()({"loss_actor": torch.tensor(1.0)}) == {}
    assert DiscriminatorAccuracyHook()(None) == {}


def test_disc_hook_logs_to_own_logger(tmp_path: Path) -> None:
    logger = CSVLogger(exp_name="run", log_dir=str(tmp_path))
    hook = DiscriminatorAccuracyHook(logger=logger)
    hook({"disc_acc": torch.tensor(0.25), "loss_discriminator": 0.5})
    hook({"disc_acc": torch.tensor(0.75), "loss_discriminator": 0.4}, step=50)
    assert _read_csv(tmp_path / "run" / "scalars" / "disc" / "acc.csv") == [(1, 0.25), (50, 0.75)]
    assert _read_csv(tmp_path / "run" / "scalars" / "disc" / "loss_discriminator.csv") == [
        (1, 0.5),
        (50, 0.4),
    ]
    assert hook.state_dict() == {"calls": 2}


def test_disc_hook_rejects_bad_input() -> None:
    hook = DiscriminatorAccuracyHook()
    with pytest.raises(ValueError, match="disc_acc_policy.*shape \\(4,\\)"):
        hook({"disc_acc_policy": torch.ones(4)})
    with pytest.raises(ValueError, match="disc_acc.*str"):
        hook({"disc_acc": "high"})
    with pytest.raises(ValueError, match="TensorDict or a mapping"):
        hook([0.5])
    with pytest.raises(ValueError, match="calls"):
        hook.load_state_dict({"frames_seen": 1})


# --------------------------------------------------------------------- inside a real Trainer


class _StandInGAILLoss(LossModule):
    """Test fixture standing in for MixedGAILLoss: a DQN loss plus a real tiny discriminator.

    The discriminator is a linear layer over (observation, one-hot action) trained with BCE on
    logits: collected pairs are labelled 0 (policy) and a fixed random set 1 (rl_expert). It emits
    the same diagnostic keys MixedGAILLoss does, and keeps a copy of every output for the test.
    """

    def __init__(self, dqn_loss: DQNLoss, obs_dim: int, num_actions: int) -> None:
        super().__init__()
        self.dqn_loss = dqn_loss
        self.discriminator = nn.Linear(obs_dim + num_actions, 1)
        generator = torch.Generator().manual_seed(0)
        expert_obs = torch.randn(16, obs_dim, generator=generator)
        expert_act = nn.functional.one_hot(torch.zeros(16, dtype=torch.long), num_actions).float()
        self.register_buffer("expert_pairs", torch.cat([expert_obs, expert_act], -1))
        self.outputs: list[TensorDictBase] = []

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.dqn_loss(tensordict)
        policy_pairs = torch.cat([tensordict["observation"], tensordict["action"].float()], -1)
        logit_policy = self.discriminator(policy_pairs)
        logit_expert = self.discriminator(self.expert_pairs)
        bce = nn.functional.binary_cross_entropy_with_logits
        loss_d = bce(logit_policy, torch.zeros_like(logit_policy)) + bce(
            logit_expert, torch.ones_like(logit_expert)
        )
        with torch.no_grad():
            correct = torch.cat([logit_policy <= 0, logit_expert > 0]).float()
            d_all = torch.sigmoid(torch.cat([logit_policy, logit_expert]))
            entropy = -(d_all * d_all.log() + (1 - d_all) * (1 - d_all).log()).mean()
            out.set("disc_acc", correct.mean())
            out.set("disc_acc_policy", (logit_policy <= 0).float().mean())
            out.set("disc_acc_rl_expert", (logit_expert > 0).float().mean())
            out.set("disc_mean_d_policy", torch.sigmoid(logit_policy).mean())
            out.set("disc_mean_d_rl_expert", torch.sigmoid(logit_expert).mean())
            out.set("disc_entropy", entropy)
        out.set("loss_discriminator", loss_d)
        self.outputs.append(out.detach().clone())
        return out


def _read_csv(path: Path) -> list[tuple[int, float]]:
    with open(path, newline="") as handle:
        return [(int(step), float(value)) for step, value in csv.reader(handle)]


def _reference_scores_per_batch(batches: list[TensorDictBase]) -> list[list[float]]:
    """Scores of the episodes ending in each batch, by walking the raw rewards across batches."""
    per_batch, total = [], 0.0
    for batch in batches:
        ended = []
        for r, d in zip(
            batch["next", "reward"].reshape(-1).tolist(),
            batch["next", "done"].reshape(-1).tolist(),
            strict=True,
        ):
            total += r
            if d:
                ended.append(total)
                total = 0.0
        per_batch.append(ended)
    return per_batch


@pytest.mark.slow
@pytest.mark.parametrize("use_stepper", [False, True], ids=["optimizer_hook", "stepper"])
def test_hooks_inside_real_trainer_log_recomputable_values(
    tmp_path: Path, use_stepper: bool
) -> None:
    torch.manual_seed(0)
    frames_per_batch, total_frames, optim_steps = 40, 200, 2
    env = _cartpole()
    env.set_seed(0)
    obs_dim = env.observation_spec["observation"].shape[-1]
    num_actions = env.action_spec.shape[-1]
    actor = QValueActor(
        MLP(out_features=num_actions, num_cells=[16]), spec=env.action_spec, in_keys=["observation"]
    )
    actor(env.reset())  # initialise the lazy layers
    # Half-random actions give episodes of varied length, hence a non-trivial score spread.
    policy = TensorDictSequential(actor, EGreedyModule(env.action_spec, eps_init=0.5, eps_end=0.5))
    loss = _StandInGAILLoss(
        DQNLoss(actor, action_space=env.action_spec, delay_value=False), obs_dim, num_actions
    )
    collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=total_frames)
    logger = make_logger("csv", exp_name="trainer", log_dir=tmp_path)
    trainer = Trainer(
        collector=collector,
        total_frames=total_frames,
        frame_skip=1,
        optim_steps_per_batch=optim_steps,
        loss_module=loss,
        optimizer=torch.optim.Adam(loss.parameters(), lr=1e-2),
        # Both ways torchrl 0.15 runs an optimisation step hand the full loss output to the hooks.
        optimization_stepper=DefaultOptimizationStepper() if use_stepper else None,
        logger=logger,
        progress_bar=False,
        log_interval=0,
    )
    batches: list[TensorDictBase] = []
    trainer.register_op("batch_process", lambda batch: batches.append(batch.clone()))
    ScoreHook().register(trainer)
    DiscriminatorAccuracyHook().register(trainer)
    with pytest.raises(ValueError, match="twice"):
        ScoreHook(logger=logger).register(trainer, name="score_again")
    trainer.train()

    num_batches = total_frames // frames_per_batch
    assert len(batches) == num_batches
    assert len(loss.outputs) == num_batches * optim_steps
    scalars = tmp_path / "trainer" / "scalars"

    # train/score/*: one row per batch in which an episode ended, at that batch's frame count.
    per_batch = _reference_scores_per_batch(batches)
    expected_rows = {
        stat: [
            ((i + 1) * frames_per_batch, _stats(scores)[f"train/score/{stat}"])
            for i, scores in enumerate(per_batch)
            if scores
        ]
        for stat in SCORE_KEYS
    }
    assert sum(map(len, per_batch)) >= 5, "too few episodes to test anything"
    for stat, expected in expected_rows.items():
        rows = _read_csv(scalars / "train" / "score" / f"{stat}.csv")
        assert [step for step, _ in rows] == [step for step, _ in expected], stat
        np.testing.assert_allclose([v for _, v in rows], [v for _, v in expected], rtol=1e-5)

    # disc/*: one row per batch, the mean over that batch's optimisation steps.
    for name in ("acc", "acc_policy", "acc_rl_expert", "mean_d_policy", "entropy"):
        rows = _read_csv(scalars / "disc" / f"{name}.csv")
        expected = [
            float(
                torch.stack(
                    [
                        o[f"disc_{name}"]
                        for o in loss.outputs[i * optim_steps : (i + 1) * optim_steps]
                    ]
                ).mean()
            )
            for i in range(num_batches)
        ]
        assert [step for step, _ in rows] == [
            (i + 1) * frames_per_batch for i in range(num_batches)
        ]
        np.testing.assert_allclose([v for _, v in rows], expected, rtol=1e-5, atol=1e-7)
    losses = _read_csv(scalars / "disc" / "loss_discriminator.csv")
    expected_losses = [
        float(
            torch.stack(
                [
                    o["loss_discriminator"]
                    for o in loss.outputs[i * optim_steps : (i + 1) * optim_steps]
                ]
            ).mean()
        )
        for i in range(num_batches)
    ]
    np.testing.assert_allclose([v for _, v in losses], expected_losses, rtol=1e-5)
    # The discriminator really trained: its loss went down over the run.
    assert expected_losses[-1] < expected_losses[0]
    assert not (scalars / "disc" / "acc_human.csv").exists()
