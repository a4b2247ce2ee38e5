"""GAIL / hybrid trainer on gymnasium's Pendulum-v1 with scripted experts.

The RL expert is a scripted energy-pumping swing-up controller with a PD balance at the top
(labelled ``rl_expert``: it stands in for a trained agent); the ``human_proxy`` is a weaker,
noisy variant of it. Neither is a person, so nothing here is labelled ``human``.
"""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest
import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import (
    Compose,
    DoubleToFloat,
    EnvBase,
    ExplorationType,
    GymWrapper,
    TransformedEnv,
    set_exploration_type,
)
from torchrl.envs.transforms import ActionScaling, ObservationNorm
from torchrl.modules import IndependentNormal
from torchrl.objectives import ClipPPOLoss

import hybrid_torchrl.algorithms.gail as gail_module
from hybrid_torchrl.algorithms.gail import GAILConfig, load_gail, train_gail
from hybrid_torchrl.collectors import CollectorConfig
from hybrid_torchrl.data import ExpertDataset, record_episodes
from hybrid_torchrl.data.writer import REQUIRED_KEYS
from hybrid_torchrl.modules import GaussianSampler, ObservationNormalizer
from hybrid_torchrl.trainers.checkpoint import load_checkpoint, save_checkpoint


@pytest.fixture(autouse=True)
def _one_thread():
    # Small networks on a shared 2-core machine: OpenMP threads only contend.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


MAX_SPEED = 8.0
"""Pendulum-v1's largest angular velocity; the env below divides the velocity feature by it."""


def make_pendulum(num_envs: int, seed: int, device: str | torch.device = "cpu") -> EnvBase:
    """Pendulum-v1 as ``num_envs`` synchronous copies; torque [-2, 2] rescaled to [-1, 1] and
    the angular velocity to [-1, 1] (as the TORCS features come pre-scaled)."""
    vector = gym.make_vec(
        "Pendulum-v1",
        num_envs=num_envs,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP},
    )
    transforms = Compose(
        DoubleToFloat(),
        ActionScaling(),
        ObservationNorm(
            loc=torch.zeros(3),
            scale=torch.tensor([1.0, 1.0, MAX_SPEED]),
            in_keys=["observation"],
            standard_normal=True,
        ),
    )
    env = GymWrapper(vector, device=device)
    # torchrl wraps a vector env in a TransformedEnv of its own: extend that one.
    env = (
        env.append_transform(transforms)
        if isinstance(env, TransformedEnv)
        else (TransformedEnv(env, transforms))
    )
    env.set_seed(seed)
    return env


def swing_up(
    td: TensorDictBase, *, pump: float = 1.0, kp: float = 10.0, kd: float = 2.0, noise: float = 0.0
) -> TensorDictBase:
    """Energy pumping far from the top, PD control near it; writes the action in [-1, 1].

    With Pendulum's m = l = 1, g = 10 the energy relative to the upright rest is
    ``thdot**2 / 6 + 5 cos(th) - 5``, and torque ``u`` changes it at the rate ``u * thdot``.
    """
    obs = td["observation"]
    cos, sin, velocity = obs[..., 0], obs[..., 1], obs[..., 2] * MAX_SPEED
    theta = torch.atan2(sin, cos)
    energy = velocity**2 / 6 + 5 * cos
    direction = torch.where(velocity >= 0, 1.0, -1.0)
    pumping = torch.where(energy < 5, 2.0 * pump * direction, -0.5 * direction)
    balance = -(kp * theta + kd * velocity)
    torque = torch.where(cos > 0.85, balance, pumping)
    if noise:
        torque = torque + noise * 2 * torch.randn_like(torque)
    td["action"] = (torque / 2).clamp(-1, 1).unsqueeze(-1)
    return td


def scripted_expert(td: TensorDictBase) -> TensorDictBase:
    return swing_up(td)


def scripted_human_proxy(td: TensorDictBase) -> TensorDictBase:
    return swing_up(td, pump=0.6, kp=7.0, kd=1.0, noise=0.3)


class RecordingLogger:
    """A torchrl-logger stand-in that keeps every scalar in memory."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, float, int]] = []

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        self.rows.append((name, float(value), int(step)))

    def values(self, name: str) -> list[tuple[int, float]]:
        return [(step, value) for key, value, step in self.rows if key == name]

    def names(self) -> set[str]:
        return {name for name, _, _ in self.rows}


class Interrupt(RuntimeError):
    """Raised from a callback to stop a run in the middle, like a kill."""


@pytest.fixture(scope="module")
def experts(tmp_path_factory) -> dict[str, ExpertDataset]:
    root = tmp_path_factory.mktemp("pendulum_experts")
    recorded = {}
    for name, policy, source in (
        ("rl_expert", scripted_expert, "rl_expert"),
        ("human_proxy", scripted_human_proxy, "human_proxy"),
    ):
        torch.manual_seed(7)
        recorded[name] = record_episodes(
            make_pendulum(4, 123),
            policy,
            root / name,
            episodes=8,
            source=source,
            env_id="Pendulum-v1",
            policy_id=f"scripted_swing_up_{name}",
            frames_per_batch=800,
        )
    return recorded


def small_config(**overrides) -> GAILConfig:
    values = dict(
        total_frames=256,
        num_envs=2,
        frames_per_batch=128,
        g_step=1,
        d_step=2,
        ppo_epochs=2,
        minibatch_size=64,
        policy_hidden=[16],
        adversary_hidden=16,
        checkpoint_every=128,
    )
    values.update(overrides)
    return GAILConfig(**values)


def pendulum_reward(observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """Pendulum-v1's reward from the pre-step observation and the [-1, 1] action."""
    theta = torch.atan2(observation[..., 1], observation[..., 0])
    velocity = observation[..., 2] * MAX_SPEED
    torque = 2 * action[..., 0]
    return -(theta**2 + 0.1 * velocity**2 + 0.001 * torque**2)


def test_scripted_experts_are_ordered(experts) -> None:
    expert = torch.tensor(experts["rl_expert"].episode_returns).mean()
    proxy = torch.tensor(experts["human_proxy"].episode_returns).mean()
    assert experts["rl_expert"].source == "rl_expert"
    assert experts["human_proxy"].source == "human_proxy"
    assert expert > proxy > -700, (expert, proxy)


def test_defaults_are_baselines_gail() -> None:
    config = GAILConfig()
    assert (config.g_step, config.d_step) == (3, 1)
    assert config.policy_entropy_coef == 0.0
    assert config.d_entropy_coef == 1e-3
    assert config.adversary_hidden == 100
    assert config.policy_hidden == [100, 100]
    assert (config.gamma, config.gae_lambda) == (0.995, 0.97)
    # TRPO: the trpo_mpi.learn call of Baselines' gail/run_mujoco.py, and gail/trpo_mpi.py.
    assert (config.max_kl, config.cg_iters, config.cg_damping) == (0.01, 10, 0.1)
    assert (config.vf_iters, config.vf_lr, config.vf_minibatch_size) == (5, 1e-3, 128)
    assert (config.line_search_steps, config.kl_tolerance, config.fisher_subsample) == (10, 1.5, 5)
    # ob_rms in front of the policy and value, obs_rms in front of the discriminator
    assert config.normalize_observations is True
    # gail/adversary.py's tanh layers; mlp_policy.py's normc and fully_connected's Glorot starts
    assert (config.adversary_activation, config.weight_init) == ("tanh", "baselines")
    assert config.policy_update == "ppo"
    # Baselines' is "normal"; students saved before the field existed are tanh-Gaussians
    assert config.policy_distribution == "tanh_normal"
    # 5e6 frames in batches of 1024, a discriminator step of one minibatch after every 3
    assert config.discriminator_steps == 5_000_000 // 1024 // 3 == 1627


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"frames_per_batch": 129}, "multiple of"),
        ({"minibatch_size": 512}, "minibatch_size"),
        ({"gamma": 1.5}, "gamma"),
        ({"d_lr": 0.0}, "d_lr"),
        ({"g_step": 0}, "g_step"),
        ({"policy_hidden": [0]}, "policy_hidden"),
        ({"d_entropy_coef": -1.0}, "d_entropy_coef"),
        ({"policy_update": "sac"}, r"policy_update must be one of \('trpo', 'ppo'\), got 'sac'"),
        ({"max_kl": 0.0}, r"max_kl must be > 0, got 0\.0"),
        ({"cg_iters": 0}, r"cg_iters must be a positive int, got 0"),
        ({"policy_update": "trpo", "vf_minibatch_size": 256}, "vf_minibatch_size"),
        ({"policy_update": "trpo", "policy_entropy_coef": 0.01}, "policy_entropy_coef"),
        (
            {"adversary_activation": "sigmoid"},
            r"adversary_activation must be one of \['relu', 'tanh'\], got 'sigmoid'",
        ),
        ({"weight_init": "he"}, r"weight_init must be one of \('baselines', 'pytorch'\), got 'he'"),
        (
            {"policy_distribution": "beta"},
            r"policy_distribution must be one of \('tanh_normal', 'normal'\), got 'beta'",
        ),
    ],
)
def test_config_rejects_bad_values(overrides, message) -> None:
    with pytest.raises(ValueError, match=message):
        small_config(**overrides)


def test_missing_or_mislabelled_data_is_refused(experts, tmp_path: Path) -> None:
    def run(**kwargs):
        return train_gail(make_pendulum, small_config(), tmp_path, progress=False, **kwargs)

    with pytest.raises(ValueError, match="rl_expert data is needed"):
        run(human=experts["human_proxy"], alpha=0.5)
    with pytest.raises(ValueError, match="human data is needed"):
        run(rl_expert=experts["rl_expert"], alpha=0.5)
    with pytest.raises(ValueError, match="human data is needed"):
        run(rl_expert=experts["rl_expert"], alpha=0.0)
    with pytest.raises(ValueError, match="alpha must lie in"):
        run(rl_expert=experts["rl_expert"], human=experts["human_proxy"], alpha=1.5)
    with pytest.raises(ValueError, match="source 'rl_expert', got 'human_proxy'"):
        run(rl_expert=experts["human_proxy"], human=experts["human_proxy"], alpha=0.5)
    with pytest.raises(ValueError, match="'human' or 'human_proxy', got 'rl_expert'"):
        run(rl_expert=experts["rl_expert"], human=experts["rl_expert"], alpha=0.5)
    assert not (tmp_path / "checkpoint.pt").exists()


def test_dataset_of_another_env_is_refused(experts, tmp_path: Path) -> None:
    episode = TensorDict({key: torch.zeros(4, 1) for key in REQUIRED_KEYS}, batch_size=[4])
    episode.set("observation", torch.zeros(4, 5)).set(("next", "observation"), torch.zeros(4, 5))
    for key in (("next", "done"), ("next", "terminated"), ("next", "truncated")):
        episode.set(key, torch.tensor([[False], [False], [False], [True]]))
    with ExpertDataset.writer(tmp_path / "other", source="human_proxy", env_id="Other-v0") as w:
        w.add_episode(episode)
    with pytest.raises(ValueError, match=r"'observation' has shape \(5,\).*\(3,\)"):
        train_gail(
            make_pendulum,
            small_config(),
            tmp_path / "run",
            human=ExpertDataset.open(tmp_path / "other"),
            alpha=0.0,
            progress=False,
        )


def test_ppo_sees_the_discriminator_reward_and_the_score_is_the_envs(
    experts, tmp_path: Path
) -> None:
    # One env and 200-frame batches: every batch is exactly one Pendulum episode.
    config = small_config(total_frames=600, num_envs=1, frames_per_batch=200, minibatch_size=50)
    checked: list[dict[str, torch.Tensor]] = []

    def check(batch: TensorDictBase, discriminator: TensorDictModule) -> None:
        with torch.no_grad():
            logits = discriminator(batch.select("observation", "action").clone())["d_logits"]
        checked.append(
            {
                "reward": batch["next", "reward"].clone(),
                "softplus": F.softplus(logits),
                "env_reward": batch["next", "env_reward"].clone(),
                "by_hand": pendulum_reward(batch["observation"], batch["action"]),
                "has_advantage": torch.tensor("advantage" in batch.keys()),
            }
        )

    logger = RecordingLogger()
    train_gail(
        make_pendulum,
        config,
        tmp_path,
        rl_expert=experts["rl_expert"],
        human=experts["human_proxy"],
        alpha=0.5,
        logger=logger,
        progress=False,
        on_batch=check,
    )
    assert len(checked) == 3
    for batch in checked:
        torch.testing.assert_close(batch["reward"], batch["softplus"])
        assert (batch["reward"] > 0).all()
        torch.testing.assert_close(batch["env_reward"].squeeze(-1), batch["by_hand"])
        assert bool(batch["has_advantage"])
    # The discriminator learned between batches, and the reward followed it.
    assert not torch.allclose(checked[0]["reward"], checked[-1]["reward"])

    scores = [value for _, value in logger.values("train/score/mean")]
    env_returns = [float(batch["env_reward"].sum()) for batch in checked]
    disc_returns = [float(batch["reward"].sum()) for batch in checked]
    assert scores == pytest.approx(env_returns, rel=1e-4)
    assert all(score < 0 < disc for score, disc in zip(scores, disc_returns, strict=True))
    disc_rewards = [value for _, value in logger.values("train/disc_reward")]
    assert disc_rewards == pytest.approx([r / 200 for r in disc_returns], rel=1e-4)


class Untouchable:
    """Stands in for a dataset that must never be read: any use of it fails the test."""

    def __init__(self, name: str) -> None:
        object.__setattr__(self, "name", name)

    def __getattr__(self, attribute: str):
        raise AssertionError(f"the {self.name} data was read ({attribute!r}) at zero weight")


@pytest.mark.parametrize(
    ("alpha", "given", "absent"),
    [(0.0, "human", "rl_expert"), (1.0, "rl_expert", "human")],
)
def test_one_source_is_enough_at_the_ends_of_alpha(
    experts, tmp_path: Path, monkeypatch, alpha: float, given: str, absent: str
) -> None:
    data = {"rl_expert": experts["rl_expert"], "human": experts["human_proxy"]}
    initial: dict[str, torch.Tensor] = {}
    real_policy = gail_module.make_gail_policy

    def policy_spy(*args, **kwargs):
        policy = real_policy(*args, **kwargs)
        initial.update({k: v.detach().clone() for k, v in policy.state_dict().items()})
        return policy

    groups_seen: list[set[str]] = []

    class LossSpy(gail_module.MixedGAILLoss):
        def forward(self, tensordict):
            groups_seen.append(set(tensordict.keys()))
            return super().forward(tensordict)

    monkeypatch.setattr(gail_module, "make_gail_policy", policy_spy)
    monkeypatch.setattr(gail_module, "MixedGAILLoss", LossSpy)
    logger = RecordingLogger()
    policy = train_gail(
        make_pendulum,
        small_config(),
        tmp_path,
        alpha=alpha,
        logger=logger,
        progress=False,
        # The zero-weight source is given too, as something that fails when read.
        **{given: data[given], absent: Untouchable(absent)},
    )
    # g_step 1, d_step 2, two batches: four discriminator minibatches, each of the policy's
    # pairs and the given source's only.
    assert groups_seen == [{"policy", given}] * 4
    names = logger.names()
    assert {"disc/acc", "disc/acc_policy", f"disc/acc_{given}", "disc/entropy"} <= names
    assert f"disc/acc_{absent}" not in names
    assert {"train/loss_objective", "train/loss_critic", "train/kl_approx"} <= names
    assert "train/loss_entropy" not in names  # Baselines' policy entropy coefficient is 0
    assert len(logger.values("disc/acc")) == 2  # g_step 1: one discriminator step per batch
    assert all(0 <= v <= 1 for _, v in logger.values("disc/acc"))
    run = json.loads((tmp_path / "imitation.json").read_text())
    assert run["alpha"] == alpha
    assert run["sources"] == {given: data[given].source}
    assert set(run["datasets"]) == {given}
    # PPO moved the policy away from its initial weights.
    trained = policy.state_dict()
    assert set(trained) == set(initial)
    assert any(not torch.equal(trained[k], initial[k]) for k in initial)


def test_collector_backend_reaches_make_collector(experts, tmp_path: Path, monkeypatch) -> None:
    import hybrid_torchrl.algorithms.loop as loop

    calls: list[dict] = []
    real = loop.make_collector

    def spy(source, policy, **kwargs):
        calls.append({"source": source, **kwargs})
        # Collect in this process whatever the backend: the test checks what was asked for.
        kwargs.update(backend="single", num_workers=1)
        return real(source() if callable(source) else source, policy, **kwargs)

    monkeypatch.setattr(loop, "make_collector", spy)
    train_gail(
        make_pendulum,
        small_config(total_frames=200),  # rounded up to whole 128-frame batches
        tmp_path,
        human=experts["human_proxy"],
        alpha=0.0,
        seed=4,
        progress=False,
        collector=CollectorConfig(backend="multiprocess", num_workers=2, sync=True),
    )
    (call,) = calls
    assert (call["backend"], call["num_workers"], call["sync"]) == ("multiprocess", 2, True)
    assert (call["frames_per_batch"], call["total_frames"]) == (128, 200)
    assert call["trust_policy"] is True
    env = call["source"]()
    assert env.batch_size == torch.Size([1])
    assert "episode_reward" in env.observation_spec.keys()
    env.close()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["frames"] == 256


@pytest.mark.slow
def test_multiprocess_backend_trains(experts, tmp_path: Path) -> None:
    shapes: list[torch.Size] = []
    train_gail(
        make_pendulum,
        small_config(),
        tmp_path,
        human=experts["human_proxy"],
        alpha=0.0,
        progress=False,
        collector=CollectorConfig(backend="multiprocess", num_workers=2),
        on_batch=lambda batch, _: shapes.append(batch.batch_size),
    )
    # [workers, envs per worker, steps]: 128 frames from 2 workers of one env each.
    assert shapes == [torch.Size([2, 1, 64])] * 2
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert (state["frames"], state["batches"]) == (256, 2)
    assert (tmp_path / "policy.pt").is_file()


@pytest.mark.parametrize("policy_update", ["ppo", "trpo"])
def test_interrupted_run_resumes_and_refuses_another_alpha(
    experts, tmp_path: Path, monkeypatch, policy_update: str
) -> None:
    # TRPO: keep the trust region exact (Baselines tolerates 1.5 max_kl), whole 64-pair minibatches.
    config = small_config(
        total_frames=512, policy_update=policy_update, kl_tolerance=1.0, vf_minibatch_size=64
    )
    kwargs = dict(rl_expert=experts["rl_expert"], human=experts["human_proxy"], progress=False)
    seen: list[int] = []
    initial: dict[str, torch.Tensor] = {}
    real_policy = gail_module.make_gail_policy

    def policy_spy(*args, **kwargs):
        policy = real_policy(*args, **kwargs)
        if not initial:
            initial.update({k: v.detach().clone() for k, v in policy.state_dict().items()})
        return policy

    monkeypatch.setattr(gail_module, "make_gail_policy", policy_spy)
    first_logger = RecordingLogger()

    def stop_at_third(batch: TensorDictBase, discriminator: TensorDictModule) -> None:
        seen.append(batch.numel())
        if len(seen) == 3:
            raise Interrupt

    with pytest.raises(Interrupt):
        train_gail(
            make_pendulum,
            config,
            tmp_path,
            alpha=0.5,
            on_batch=stop_at_third,
            logger=first_logger,
            **kwargs,
        )
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert (state["frames"], state["batches"]) == (256, 2)
    assert state["policy_update"] == policy_update
    assert ("trpo_loss" in state) == (policy_update == "trpo")

    before = (tmp_path / "checkpoint.pt").read_bytes()
    with pytest.raises(ValueError, match="alpha=0.5"):
        train_gail(make_pendulum, config, tmp_path, alpha=0.8, **kwargs)
    other = "ppo" if policy_update == "trpo" else "trpo"
    with pytest.raises(ValueError, match=f"policy_update={policy_update!r}"):
        train_gail(
            make_pendulum,
            small_config(total_frames=512, policy_update=other, vf_minibatch_size=64),
            tmp_path,
            alpha=0.5,
            **kwargs,
        )
    assert (tmp_path / "checkpoint.pt").read_bytes() == before

    resumed: list[int] = []
    logger = RecordingLogger()
    policy = train_gail(
        make_pendulum,
        config,
        tmp_path,
        alpha=0.5,
        logger=logger,
        on_batch=lambda batch, _: resumed.append(batch.numel()),
        **kwargs,
    )
    assert sum(resumed) == 512 - 256
    assert min(step for _, _, step in logger.rows) > 256
    assert load_checkpoint(tmp_path / "checkpoint.pt")["frames"] == 512
    # The policy moved away from its initial weights.
    trained = policy.state_dict()
    assert any(not torch.equal(trained[k], initial[k]) for k in initial)
    names = first_logger.names() | logger.names()
    assert "train/loss_critic" in names
    if policy_update == "trpo":
        assert "train/loss_objective" not in names and "train/kl_approx" not in names
        kls = [v for _, v in first_logger.values("train/kl") + logger.values("train/kl")]
        accepted = [v for _, v in first_logger.values("train/accepted")]
        accepted += [v for _, v in logger.values("train/accepted")]
        assert len(kls) == len(accepted) == 4  # one step per batch, 2 before and 2 after
        assert all(kl <= config.max_kl for kl in kls), kls
        assert all(a in (0.0, 1.0) for a in accepted) and sum(accepted) >= 1
        assert all((kl > 0) == (a == 1.0) for kl, a in zip(kls, accepted, strict=True))
    else:
        assert {"train/loss_objective", "train/kl_approx"} <= names

    env = make_pendulum(1, 0)
    loaded = load_gail(env, tmp_path)
    td = env.reset().expand(6).clone().set("observation", torch.randn(6, 3))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        torch.testing.assert_close(loaded(td.clone())["action"], policy(td.clone())["action"])
    env.close()
    with pytest.raises(FileNotFoundError, match="policy.pt"):
        load_gail(make_pendulum(1, 0), tmp_path / "nowhere", config)


@pytest.mark.slow
def test_hybrid_policy_beats_a_random_policy(experts, tmp_path: Path) -> None:
    # Measured on this machine (seed 0): random -1265, the last training episodes -469 and the
    # deterministic policy -381 after 30,720 frames with Baselines' observation filters, tanh
    # discriminator and starting weights; the discriminator's accuracy rose from 0.26 to 0.76 by
    # its 9th step and ended at 0.44. The margins below leave room for other seeds' spread.
    config = GAILConfig(
        total_frames=30_720,
        num_envs=8,
        frames_per_batch=512,
        g_step=1,
        d_step=1,
        ppo_epochs=10,
        minibatch_size=128,
        policy_lr=2e-3,
        d_lr=1e-3,
        # A short horizon: the discriminator's reward is dense (it scores every action), and
        # Pendulum's long-horizon credit assignment is what makes PPO slow on it.
        gamma=0.9,
        gae_lambda=0.9,
        policy_hidden=[64, 64],
        adversary_hidden=64,
        checkpoint_every=1_000_000,
    )
    logger = RecordingLogger()
    policy = train_gail(
        make_pendulum,
        config,
        tmp_path,
        rl_expert=experts["rl_expert"],
        human=experts["human_proxy"],
        alpha=0.5,
        seed=0,
        logger=logger,
        progress=False,
    )
    env = make_pendulum(16, 999)
    collector = Collector(env, None, frames_per_batch=16 * 200, total_frames=16 * 200)
    random_return = float(next(iter(collector))["next", "reward"].sum() / 16)
    collector.shutdown()
    env = make_pendulum(16, 999)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(200, policy, break_when_any_done=False)
    deterministic_return = float(rollout["next", "reward"].sum() / 16)
    last = [value for _, value in logger.values("train/score/mean")[-3:]]
    trained = sum(last) / len(last)
    accuracy = logger.values("disc/acc")
    print(
        f"gail pendulum alpha=0.5: random {random_return:.0f}, last training {trained:.0f}, "
        f"deterministic {deterministic_return:.0f}, disc acc {[round(v, 2) for _, v in accuracy]}"
    )
    assert trained > random_return + 200
    assert deterministic_return > random_return + 200
    assert len(accuracy) == config.total_frames // config.frames_per_batch
    # The discriminator learns to tell the policy from the experts, then loses its lead as the
    # policy comes to resemble them: the last minibatch's accuracy scatters around 0.5 (0.29 to
    # 0.70 over the last ten steps of the run above), its best one does not.
    assert max(value for _, value in accuracy) > 0.65


def test_a_checkpoint_of_the_functional_ppo_layout_resumes(experts, tmp_path: Path) -> None:
    # Checkpoints written while ClipPPOLoss ran with functional=True name its networks'
    # parameters actor_network_params.* and critic_network_params.*.
    config = small_config(total_frames=512)
    kwargs = dict(rl_expert=experts["rl_expert"], human=experts["human_proxy"], progress=False)
    train_gail(make_pendulum, small_config(total_frames=256), tmp_path, alpha=0.5, **kwargs)
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    ppo = state["ppo_loss"]
    old = {
        key.replace("actor_network.", "actor_network_params.", 1).replace(
            "critic_network.", "critic_network_params.", 1
        ): value
        for key, value in ppo.items()
    }
    assert old.keys() != ppo.keys()
    save_checkpoint(tmp_path / "checkpoint.pt", {**state, "ppo_loss": old})
    # The loss loads strictly: the resume fails unless the old names are mapped to the new.
    train_gail(make_pendulum, config, tmp_path, alpha=0.5, **kwargs)
    assert load_checkpoint(tmp_path / "checkpoint.pt")["frames"] == 512


class _TorchrlLogProbPPOLoss(ClipPPOLoss):
    """ClipPPOLoss as torchrl ships it, with the trainer's constructor signature."""


def _per_step_sampler(actor, *, log_prob: bool) -> GaussianSampler:
    """The trainer's sampler, writing every draw's log-probability as it is made."""
    return GaussianSampler(actor, log_prob=True)


def _the_actor_itself(actor, *, log_prob: bool):
    """The collection policy as torchrl runs it: the ProbabilisticActor and its TanhNormal
    (which writes every draw's log-probability whatever the sampler was asked for)."""
    return actor


@pytest.mark.parametrize(
    ("name", "default", "distribution"),
    [
        ("_GaussianClipPPOLoss", _TorchrlLogProbPPOLoss, "tanh_normal"),
        ("GaussianSampler", _the_actor_itself, "tanh_normal"),
        ("_GaussianClipPPOLoss", _TorchrlLogProbPPOLoss, "normal"),
    ],
    ids=["torchrl-ppo-loss", "torchrl-actor", "torchrl-ppo-loss-normal"],
)
def test_the_trainers_fast_paths_train_bit_for_bit_as_torchrls_defaults(
    experts, tmp_path: Path, monkeypatch, name: str, default, distribution: str
) -> None:
    # The PPO loss scores the actions without building the TanhNormal, calls the networks
    # without their TensorDictModule plumbing and runs ClipPPOLoss's forward without its unread
    # diagnostics; the collector draws actions without building the TanhNormal, through the
    # actor's network called directly. A seeded run must end with exactly the weights of
    # ClipPPOLoss as torchrl ships it and of the ProbabilisticActor itself. (Both runs score
    # each draw as it is made: the batch scoring train_on does by default rounds otherwise,
    # test_batches_are_scored_by_the_weights_that_drew_them checks it.) A plain Gaussian's
    # actor clips its own draws to the bounds, where training keeps them raw (Baselines): only
    # its loss is compared.
    monkeypatch.setattr(gail_module, "GaussianSampler", _per_step_sampler)
    kwargs = dict(rl_expert=experts["rl_expert"], human=experts["human_proxy"], progress=False)
    config = small_config(policy_distribution=distribution)
    fast = train_gail(make_pendulum, config, tmp_path / "fast", alpha=0.5, **kwargs)
    made = []

    def counted(*args, **kw):
        made.append(default(*args, **kw))
        return made[-1]

    monkeypatch.setattr(gail_module, name, counted)
    slow = train_gail(make_pendulum, config, tmp_path / "default", alpha=0.5, **kwargs)
    # the loss; the collection policy
    assert len(made) == 1
    for key, value in fast.state_dict().items():
        assert torch.equal(value, slow.state_dict()[key]), key
    fast_state = load_checkpoint(tmp_path / "fast" / "checkpoint.pt")
    slow_state = load_checkpoint(tmp_path / "default" / "checkpoint.pt")
    for part in ("ppo_loss", "disc_loss"):
        assert _equal_states(fast_state[part], slow_state[part]), part
    # Adam's moments too
    for part in ("policy_optimizer", "disc_optimizer"):
        assert _equal_states(fast_state[part]["state"], slow_state[part]["state"]), part


def test_fused_adam_steps_within_rounding_of_single_tensor_adam() -> None:
    # The trainer's optimiser (fused) against torch's CPU default (the single-tensor loop) on
    # GAIL's policy shapes: 200 steps of the same gradients end within float32 rounding, and
    # far from where the weights started.
    def run(make):
        torch.manual_seed(0)
        net = torch.nn.Sequential(
            torch.nn.Linear(3, 100),
            torch.nn.Tanh(),
            torch.nn.Linear(100, 100),
            torch.nn.Tanh(),
            torch.nn.Linear(100, 2),
        )
        start = [p.detach().clone() for p in net.parameters()]
        optimizer = make(net.parameters(), 1e-3)
        inputs = torch.randn(200, 64, 3, generator=torch.Generator().manual_seed(1))
        for x in inputs:
            optimizer.zero_grad()
            (net(x) ** 2).mean().backward()
            optimizer.step()
        return start, [p.detach() for p in net.parameters()]

    assert (
        gail_module.fused_adam(torch.nn.Linear(2, 2).parameters(), 1e-3).defaults["fused"] is True
    )
    start, fused = run(gail_module.fused_adam)
    _, single = run(lambda params, lr: torch.optim.Adam(params, lr=lr, foreach=False))
    for first, trained, other in zip(start, fused, single, strict=True):
        assert (trained - first).abs().max() > 1e-3
        torch.testing.assert_close(trained, other, rtol=0, atol=1e-5)


@pytest.mark.parametrize(
    ("collector", "per_step"),
    [
        (None, False),
        (CollectorConfig(backend="multiprocess", num_workers=2, sync=True), False),
        (CollectorConfig(backend="multiprocess", num_workers=2, sync=False), True),
    ],
    ids=["single", "multiprocess-sync", "multiprocess-async"],
)
def test_batches_are_scored_by_the_weights_that_drew_them(
    experts, tmp_path: Path, monkeypatch, collector, per_step: bool
) -> None:
    # On-policy collectors leave the log-probabilities to train_on, which scores the whole
    # batch; an asynchronous one may hand over a batch of older weights, so its draws keep their
    # own. Either way PPO reads the log-probability of each action under the weights that drew
    # it: the actor's own TanhNormal at on_batch time (before any update of this batch). The
    # on-policy batches are scored after the observation filter takes them in (Baselines' old
    # policy is the one after its ob_rms update), so the check holds with the filter on; an
    # asynchronous batch keeps the log-probabilities of the weights and statistics that drew it,
    # which on_batch can no longer rebuild once the filter has moved, so that case runs without.
    import hybrid_torchrl.algorithms.loop as loop

    samplers, checked = [], []
    real = loop.make_collector

    def spy(source, policy, **kwargs):
        samplers.append(policy)
        kwargs.update(backend="single", num_workers=1)  # collect here: check what was asked
        return real(source if isinstance(source, EnvBase) else source(), policy, **kwargs)

    def check(batch, _):
        actor = samplers[0].actor
        with torch.no_grad():
            expected = actor.get_dist(batch.clone()).log_prob(batch["action"])
        torch.testing.assert_close(batch["action_log_prob"], expected, rtol=0, atol=1e-4)
        checked.append(batch.numel())

    monkeypatch.setattr(loop, "make_collector", spy)
    train_gail(
        make_pendulum,
        small_config(normalize_observations=not per_step),
        tmp_path,
        human=experts["human_proxy"],
        alpha=0.0,
        progress=False,
        collector=collector,
        on_batch=check,
    )
    assert [sampler.log_prob for sampler in samplers] == [per_step]
    assert checked == [128, 128]


@pytest.mark.parametrize("policy_update", ["trpo", "ppo"])
def test_the_observation_filters_take_in_each_batch_and_each_discriminator_minibatch(
    experts, tmp_path: Path, policy_update: str
) -> None:
    # Baselines' bookkeeping: the policy's (and value's) filter takes in every collected
    # observation once, before the policy step; the discriminator's takes in each minibatch's
    # policy pairs and as many expert pairs, before its step.
    seen = []
    config = small_config(policy_update=policy_update)
    train_gail(
        make_pendulum,
        config,
        tmp_path,
        rl_expert=experts["rl_expert"],
        human=experts["human_proxy"],
        alpha=0.5,
        progress=False,
        on_batch=lambda batch, _: seen.append(batch["observation"].reshape(-1, 3).clone()),
    )
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    policy_state = state["trpo_loss" if policy_update == "trpo" else "ppo_loss"]
    filters = {
        key[: -len("stats.mean")]: policy_state[key]
        for key in policy_state
        if key.endswith("stats.mean")
    }
    assert {key.split(".")[0] for key in filters} == {"actor_network", "critic_network"}
    observations = torch.cat(seen)
    assert observations.shape[0] == config.total_frames
    for prefix, mean in filters.items():
        count = policy_state[prefix + "stats.count"].item()
        assert count == pytest.approx(config.total_frames, abs=1e-3), prefix
        torch.testing.assert_close(mean, observations.mean(0), rtol=0, atol=1e-5)
    disc = state["disc_loss"]
    (count_key,) = [key for key in disc if key.endswith("stats.count")]
    d_batch = config.frames_per_batch // config.d_step
    pairs = 2 * d_batch * config.d_step * (config.total_frames // config.frames_per_batch)
    assert disc[count_key].item() == pytest.approx(pairs, abs=1e-3)
    # the saved policy brings its statistics along
    policy = load_gail(make_pendulum(1, 0), tmp_path)
    (norm,) = [m for m in policy.modules() if isinstance(m, ObservationNormalizer)]
    torch.testing.assert_close(norm.stats.mean, observations.mean(0), rtol=0, atol=1e-5)


def test_a_policy_saved_without_the_filter_loads_without_it(experts, tmp_path: Path) -> None:
    train_gail(
        make_pendulum,
        small_config(normalize_observations=False),
        tmp_path,
        human=experts["human_proxy"],
        alpha=0.0,
        progress=False,
    )
    # as a student saved before the option existed: its config.json does not name it
    config_file = tmp_path / "config.json"
    saved = json.loads(config_file.read_text())
    saved.pop("normalize_observations")
    config_file.write_text(json.dumps(saved))
    policy = load_gail(make_pendulum(1, 0), tmp_path)
    assert not any(isinstance(m, ObservationNormalizer) for m in policy.modules())
    with pytest.raises(ValueError, match=r"normalize_observations must be true or false, got 1"):
        small_config(normalize_observations=1)


def _equal_states(first, second) -> bool:
    if isinstance(first, torch.Tensor):
        return isinstance(second, torch.Tensor) and torch.equal(first, second)
    if isinstance(first, dict):
        return first.keys() == second.keys() and all(
            _equal_states(first[k], second[k]) for k in first
        )
    if isinstance(first, list | tuple):
        return len(first) == len(second) and all(map(_equal_states, first, second))
    return first == second


def _ppo_minibatch(env: EnvBase, actor, value) -> TensorDictBase:
    torch.manual_seed(5)
    obs_dim = env.observation_spec["observation"].shape[-1]
    td = TensorDict({"observation": torch.randn(32, obs_dim)}, [32])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
        value(td)  # the collection's state values, which value clipping reads
    td["action_log_prob"] = td["action_log_prob"] + 0.3 * torch.randn(32)  # ratios off 1
    td["advantage"] = torch.randn(32, 1)
    td["value_target"] = torch.randn(32, 1)
    return td


@pytest.mark.parametrize("distribution", ["tanh_normal", "normal"])
@pytest.mark.parametrize("clip_value", [None, 0.5], ids=["own-forward", "torchrl-forward"])
def test_the_ppo_loss_computes_torchrls_losses_bit_for_bit(clip_value, distribution) -> None:
    from hybrid_torchrl.modules import make_gail_policy, make_gail_value

    env = make_pendulum(1, 0)
    torch.manual_seed(0)
    actor = make_gail_policy(env, [16], distribution=distribution)
    value = make_gail_value(env, [16])
    kwargs = dict(
        clip_epsilon=0.2,
        critic_coeff=1.0,
        loss_critic_type="l2",
        normalize_advantage=True,
        functional=False,
        entropy_bonus=False,
        clip_value=clip_value,
    )
    ours = gail_module._GaussianClipPPOLoss(actor, value, **kwargs)
    assert ours.squash == (distribution == "tanh_normal")
    theirs = ClipPPOLoss(actor, value, **kwargs)
    td = _ppo_minibatch(env, actor, value)

    def run(loss):
        loss.zero_grad()
        out = loss(td.clone())
        sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
        return out, [p.grad.clone() for p in loss.parameters()]

    (fast, fast_grads), (slow, slow_grads) = run(ours), run(theirs)
    assert float(slow["clip_fraction"]) > 0  # the clipping is exercised
    for key in ("loss_objective", "loss_critic", "clip_fraction", "kl_approx"):
        assert torch.equal(fast[key], slow[key]), key
    assert all(torch.equal(a, b) for a, b in zip(fast_grads, slow_grads, strict=True))
    # torchrl's unread ratio diagnostics: only where torchrl's own forward ran
    assert ("ESS" in fast.keys()) == (clip_value is not None)


def test_a_plain_gaussian_policy_trains_on_raw_draws_and_acts_clipped(
    experts, tmp_path: Path
) -> None:
    # Baselines' policy: the draws go to the env (which clips them) and to the discriminator as
    # they are; the trained policy's deterministic action is its mean, clipped to the bounds.
    config = small_config(
        total_frames=512,
        policy_update="trpo",
        policy_distribution="normal",
        vf_minibatch_size=64,
        init_log_std=0.5,
        policy_entropy_coef=0.01,  # a plain Gaussian has TRPO's analytic entropy
    )
    kwargs = dict(rl_expert=experts["rl_expert"], human=experts["human_proxy"], progress=False)
    actions: list[torch.Tensor] = []

    def stop_at_third(batch: TensorDictBase, discriminator: TensorDictModule) -> None:
        actions.append(batch["action"].clone())
        if len(actions) == 3:
            raise Interrupt

    with pytest.raises(Interrupt):
        train_gail(make_pendulum, config, tmp_path, alpha=0.5, on_batch=stop_at_third, **kwargs)
    drawn = torch.cat(actions)
    assert (drawn.abs() > 1).any(), drawn.abs().max()  # raw draws, std e^0.5
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["policy_distribution"] == "normal"
    before = (tmp_path / "checkpoint.pt").read_bytes()
    with pytest.raises(ValueError, match="policy_distribution='normal'"):
        train_gail(
            make_pendulum,
            small_config(total_frames=512, policy_update="trpo", vf_minibatch_size=64),
            tmp_path,
            alpha=0.5,
            **kwargs,
        )
    assert (tmp_path / "checkpoint.pt").read_bytes() == before
    policy = train_gail(make_pendulum, config, tmp_path, alpha=0.5, **kwargs)

    env = make_pendulum(1, 0)
    loaded = load_gail(env, tmp_path)
    assert loaded.module[1].distribution_class is IndependentNormal
    td = env.reset().expand(64).clone().set("observation", 30 * torch.randn(64, 3))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        acted = loaded(td.clone())
        torch.testing.assert_close(acted["action"], policy(td.clone())["action"])
    torch.testing.assert_close(acted["action"], acted["loc"].clamp(-1, 1))
    env.close()
