"""The judge on synthetic behaviours: it must separate different ones and admit when it cannot."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.evaluation.judge import JudgeReport, TrajectoryJudge, as_episodes

N_ACTIONS = 4


def sticky_episodes(n: int, steps: int, *, p_change: float, seed: int) -> list[TensorDict]:
    """Random-walk states; actions held for a while and changed with probability ``p_change``."""
    generator = torch.Generator().manual_seed(seed)
    episodes = []
    for _ in range(n):
        state = torch.randn(steps, 3, generator=generator).cumsum(0) * 0.1
        action = torch.empty(steps, dtype=torch.long)
        current = int(torch.randint(N_ACTIONS, (1,), generator=generator))
        for t in range(steps):
            if torch.rand(1, generator=generator).item() < p_change:
                current = int(torch.randint(N_ACTIONS, (1,), generator=generator))
            action[t] = current
        episodes.append(TensorDict({"state": state, "action": action}, batch_size=[steps]))
    return episodes


def test_different_behaviours_are_told_apart() -> None:
    human = sticky_episodes(12, 96, p_change=0.05, seed=1)  # holds actions
    machine = sticky_episodes(12, 96, p_change=0.9, seed=2)  # jitters
    judge = TrajectoryJudge(window=16, feature_keys=("state",), n_actions=N_ACTIONS)
    threads = torch.get_num_threads()
    report = judge.fit(human, machine, seed=0, epochs=30, test_fraction=0.25)
    assert torch.get_num_threads() == threads  # the one-thread setting is restored
    assert isinstance(report, JudgeReport)
    assert report.heldout_accuracy > 0.9
    assert report.is_better_than_chance()
    assert report.n_test_episodes == (3, 3)
    # Fresh episodes of each behaviour, never seen in training.
    assert judge.identified_as_human_pct(sticky_episodes(4, 96, p_change=0.05, seed=3)) > 90.0
    assert judge.identified_as_human_pct(sticky_episodes(4, 96, p_change=0.9, seed=4)) < 10.0
    probs = judge.human_probability(human[:1])
    assert probs.shape == (11,)  # (96 - 16) / 8 + 1 windows
    assert ((probs >= 0) & (probs <= 1)).all()


def test_identical_behaviours_leave_the_judge_at_chance() -> None:
    # Many short episodes: held-out windows of one episode are correlated, so the held-out
    # figure is only as precise as the number of held-out episodes allows.
    human = sticky_episodes(60, 32, p_change=0.3, seed=5)
    machine = sticky_episodes(60, 32, p_change=0.3, seed=6)
    judge = TrajectoryJudge(window=16, n_actions=N_ACTIONS)
    report = judge.fit(human, machine, seed=0, epochs=15, test_fraction=0.5)
    assert 0.35 < report.heldout_accuracy < 0.65
    assert not report.is_better_than_chance(0.7)
    # The judge over-fits its training windows, which the held-out figure exposes.
    assert report.train_accuracy > report.heldout_accuracy


def test_continuous_actions_and_one_hot_storage() -> None:
    generator = torch.Generator().manual_seed(0)

    def episodes(noise: float, n: int) -> list[TensorDict]:
        out = []
        for _ in range(n):
            speed = torch.rand(64, 1, generator=generator)
            steer = 0.3 * torch.sin(torch.linspace(0, 6, 64)).unsqueeze(-1)
            steer = steer + noise * torch.randn(64, 1, generator=generator)
            out.append(
                TensorDict(
                    {"obs": {"speed": speed}, "action": torch.cat([steer, speed], -1)},
                    batch_size=[64],
                )
            )
        return out

    judge = TrajectoryJudge(window=8, feature_keys=(("obs", "speed"),), n_actions=None)
    report = judge.fit(episodes(0.01, 6), episodes(0.5, 6), seed=1, epochs=30)
    assert report.heldout_accuracy > 0.9
    # discrete actions stored one-hot give the same windows as indices
    index_ep = sticky_episodes(1, 32, p_change=0.5, seed=9)[0]
    one_hot_ep = index_ep.clone()
    one_hot_ep["action"] = torch.nn.functional.one_hot(index_ep["action"], N_ACTIONS)
    discrete = TrajectoryJudge(window=8, n_actions=N_ACTIONS)
    assert torch.equal(discrete.windows([index_ep]), discrete.windows([one_hot_ep]))
    # with differences, each step carries x_t and x_t - x_(t-1) (zeros at the first step)
    steps = discrete.step_features(index_ep)
    plain = TrajectoryJudge(window=8, n_actions=N_ACTIONS, differences=False)
    x = plain.step_features(index_ep)
    assert x.shape == (32, N_ACTIONS + 3) and steps.shape == (32, 2 * (N_ACTIONS + 3))
    assert torch.equal(steps[:, : x.shape[1]], x)
    assert torch.equal(steps[0, x.shape[1] :], torch.zeros(x.shape[1]))
    assert torch.equal(steps[1:, x.shape[1] :], x[1:] - x[:-1])


class _FakeDataset:
    """Duck-typed ExpertDataset: ``.td`` with transitions, ``.episodes`` as (start, end)."""

    def __init__(self, episodes: list[TensorDict]) -> None:
        self.td = torch.cat(episodes)
        bounds, start = [], 0
        for episode in episodes:
            bounds.append((start, start + episode.batch_size[0]))
            start += episode.batch_size[0]
        self.episodes = bounds


def test_dataset_like_input_is_cut_into_episodes() -> None:
    episodes = sticky_episodes(3, 20, p_change=0.5, seed=7)
    cut = as_episodes(_FakeDataset(episodes))
    assert len(cut) == 3
    for original, view in zip(episodes, cut, strict=True):
        assert torch.equal(original["action"], view["action"])


def test_bad_input_is_rejected() -> None:
    with pytest.raises(ValueError, match="window"):
        TrajectoryJudge(window=0)
    judge = TrajectoryJudge(window=16, n_actions=N_ACTIONS)
    with pytest.raises(ValueError, match="not trained"):
        judge.identified_as_human_pct(sticky_episodes(1, 32, p_change=0.5, seed=0))
    with pytest.raises(ValueError, match="at least 2 episodes"):
        judge.fit(
            sticky_episodes(1, 32, p_change=0.5, seed=0),
            sticky_episodes(3, 32, p_change=0.5, seed=1),
        )
    with pytest.raises(ValueError, match="no episode has the 16 steps"):
        judge.windows(sticky_episodes(2, 8, p_change=0.5, seed=0))
    with pytest.raises(ValueError, match="feature key 'pixels'"):
        TrajectoryJudge(feature_keys=("pixels",), n_actions=4).windows(
            sticky_episodes(1, 32, p_change=0.5, seed=0)
        )
    bad = sticky_episodes(1, 32, p_change=0.5, seed=0)
    bad[0]["action"][3] = 7
    with pytest.raises(ValueError, match=r"\[0, 3\]"):
        judge.windows(bad)
    with pytest.raises(ValueError, match="single TensorDict"):
        as_episodes(bad[0])


def _write_dataset(path, episodes: list[TensorDict], source: str):
    from hybrid_torchrl.data import ExpertDataset

    with ExpertDataset.writer(path, source=source, env_id="Toy/Sticky-v0") as writer:
        for episode in episodes:
            steps = episode.batch_size[0]
            done = torch.zeros(steps, 1, dtype=torch.bool)
            done[-1] = True
            full = episode.clone()
            full["observation"] = episode["state"]
            full["next"] = TensorDict(
                {
                    "observation": episode["state"],
                    "reward": torch.zeros(steps, 1),
                    "done": done,
                    "terminated": done.clone(),
                    "truncated": torch.zeros(steps, 1, dtype=torch.bool),
                },
                batch_size=[steps],
            )
            writer.add_episode(full)
    return ExpertDataset.open(path)


def test_expert_dataset_folders_as_input(tmp_path) -> None:
    human = _write_dataset(
        tmp_path / "proxy", sticky_episodes(12, 96, p_change=0.05, seed=1), "human_proxy"
    )
    machine = _write_dataset(
        tmp_path / "dqn", sticky_episodes(12, 96, p_change=0.9, seed=2), "agent"
    )
    assert len(as_episodes(tmp_path / "proxy")) == 12
    judge = TrajectoryJudge(window=16, n_actions=N_ACTIONS)
    report = judge.fit(str(tmp_path / "proxy"), machine, seed=0, epochs=30)
    assert report.heldout_accuracy > 0.9
    scores = judge.score_agents({"human_proxy": human, "dqn": tmp_path / "dqn"})
    assert scores["human_proxy"] > 90.0 and scores["dqn"] < 10.0
