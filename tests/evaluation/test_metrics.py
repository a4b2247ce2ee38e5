"""Hand-computed checks of the human-likeness metrics."""

from __future__ import annotations

import math

import pytest
import torch

from hybrid_torchrl.evaluation.metrics import (
    action_change_rate,
    action_histogram_jsd,
    action_mae,
    action_mse,
    distribution_distance,
    gaussian_log_likelihood,
    jensen_shannon_divergence,
    top1_agreement,
    wasserstein_1d,
    wilson_interval,
)


def test_top1_agreement_logits_indices_and_one_hot() -> None:
    logits = torch.tensor([[2.0, 0.1, 0.0], [0.0, 1.0, 0.5], [3.0, -1.0, 4.0], [0.0, 0.0, 1.0]])
    human = torch.tensor([0, 2, 2, 2])  # argmax is [0, 1, 2, 2]: 3 of 4 agree
    assert top1_agreement(logits, human) == pytest.approx(0.75)
    assert top1_agreement(torch.tensor([0, 1, 2, 2]), human) == pytest.approx(0.75)
    one_hot = torch.nn.functional.one_hot(human, 3)
    assert top1_agreement(logits, one_hot) == pytest.approx(0.75)
    assert top1_agreement(logits, human.unsqueeze(-1)) == pytest.approx(0.75)


def test_top1_agreement_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="steps"):
        top1_agreement(torch.zeros(3, 2), torch.zeros(4, dtype=torch.long))
    with pytest.raises(ValueError, match="empty"):
        top1_agreement(torch.zeros(0, 2), torch.zeros(0, dtype=torch.long))
    with pytest.raises(ValueError, match="integer"):
        top1_agreement(torch.tensor([0.5, 1.0]), torch.tensor([0, 1]))


def test_mse_mae_by_hand() -> None:
    pred = torch.tensor([[0.0, 1.0], [0.5, -1.0]])
    human = torch.tensor([[1.0, 1.0], [0.0, 0.0]])
    # squared errors 1, 0, 0.25, 1 -> 2.25 / 4; absolute 1, 0, 0.5, 1 -> 2.5 / 4
    assert action_mse(pred, human) == pytest.approx(2.25 / 4)
    assert action_mae(pred, human) == pytest.approx(2.5 / 4)
    with pytest.raises(ValueError, match="shape"):
        action_mse(pred, human[:1])


def test_gaussian_log_likelihood_by_hand() -> None:
    mean = torch.tensor([[0.0, 1.0], [0.5, 0.0]])
    std = torch.tensor([[1.0, 2.0], [0.5, 1.0]])
    human = torch.tensor([[1.0, 1.0], [0.0, 0.0]])

    def log_normal(x: float, mu: float, sigma: float) -> float:
        return -((x - mu) ** 2) / (2 * sigma**2) - math.log(sigma) - 0.5 * math.log(2 * math.pi)

    step0 = log_normal(1.0, 0.0, 1.0) + log_normal(1.0, 1.0, 2.0)
    step1 = log_normal(0.0, 0.5, 0.5) + log_normal(0.0, 0.0, 1.0)
    expected = (step0 + step1) / 2
    assert gaussian_log_likelihood(mean, std, human) == pytest.approx(expected)
    # a scalar std broadcasts
    scalar = gaussian_log_likelihood(mean, torch.tensor(1.0), human)
    by_hand = (
        sum(
            log_normal(h, m, 1.0)
            for h, m in zip(human.flatten().tolist(), mean.flatten().tolist(), strict=True)
        )
        / 2
    )
    assert scalar == pytest.approx(by_hand)
    with pytest.raises(ValueError, match="std must be > 0"):
        gaussian_log_likelihood(mean, torch.zeros(2, 2), human)


def test_jsd_by_hand() -> None:
    # p = [1, 0], q = [0.5, 0.5]: m = [0.75, 0.25]
    # KL(p||m) = log2(1/0.75); KL(q||m) = 0.5 log2(0.5/0.75) + 0.5 log2(0.5/0.25)
    kl_p = math.log2(1 / 0.75)
    kl_q = 0.5 * math.log2(0.5 / 0.75) + 0.5 * math.log2(2.0)
    expected = 0.5 * kl_p + 0.5 * kl_q
    assert jensen_shannon_divergence(
        torch.tensor([2.0, 0.0]), torch.tensor([1.0, 1.0])
    ) == pytest.approx(expected)
    assert jensen_shannon_divergence(
        torch.tensor([1.0, 0.0]), torch.tensor([0.0, 3.0])
    ) == pytest.approx(1.0)


def test_action_histogram_jsd() -> None:
    agent = torch.tensor([0, 0, 0, 0])
    human = torch.tensor([0, 1, 0, 1])
    kl_p = math.log2(1 / 0.75)
    kl_q = 0.5 * math.log2(0.5 / 0.75) + 0.5 * math.log2(2.0)
    assert action_histogram_jsd(agent, human, n_actions=3) == pytest.approx(0.5 * (kl_p + kl_q))
    assert action_histogram_jsd(human, human.flip(0), n_actions=2) == pytest.approx(0.0)
    assert action_histogram_jsd(torch.tensor([2, 2]), torch.tensor([0, 1]), 3) == pytest.approx(1.0)
    one_hot = torch.nn.functional.one_hot(human, 2)
    assert action_histogram_jsd(agent, one_hot, n_actions=2) == pytest.approx(0.5 * (kl_p + kl_q))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        action_histogram_jsd(torch.tensor([0, 2]), human, n_actions=2)


def test_action_change_rate_with_episode_ids_and_done() -> None:
    actions = torch.tensor([0, 0, 1, 1, 2, 2, 0])
    # within-episode pairs: ep0 = steps 0..3 -> (0,0) (0,1) (1,1): 1 change of 3
    # ep1 = steps 4..6 -> (2,2) (2,0): 1 change of 2; boundary (1,2) not counted
    ids = torch.tensor([0, 0, 0, 0, 1, 1, 1])
    assert action_change_rate(actions, ids) == pytest.approx(2 / 5)
    done = torch.tensor([False, False, False, True, False, False, True]).unsqueeze(-1)
    assert action_change_rate(actions, done=done) == pytest.approx(2 / 5)
    # as one episode: changes at (0,1) (1,2) (2,0): 3 of 6 pairs
    assert action_change_rate(actions) == pytest.approx(3 / 6)
    one_hot = torch.nn.functional.one_hot(actions, 3)
    assert action_change_rate(one_hot, ids) == pytest.approx(2 / 5)


def test_action_change_rate_continuous_tolerance() -> None:
    actions = torch.tensor([[0.0, 0.0], [0.01, 0.0], [0.5, 0.0], [0.5, 0.0]])
    assert action_change_rate(actions) == pytest.approx(2 / 3)
    assert action_change_rate(actions, atol=0.05) == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="at least 2 steps"):
        action_change_rate(torch.tensor([1, 2]), torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="episode_ids has 3 steps"):
        action_change_rate(torch.tensor([1, 2]), torch.tensor([0, 0, 0]))


def test_wasserstein_by_hand() -> None:
    # Equal sizes: mean absolute difference of sorted samples: |0-1| + |1-3| = 3 -> 1.5
    assert wasserstein_1d(torch.tensor([1.0, 0.0]), torch.tensor([3.0, 1.0])) == pytest.approx(1.5)
    # Unequal sizes: u = {0}, v = {0, 2}; |F_u - F_v| = 0.5 on [0, 2) -> 1.0
    assert wasserstein_1d(torch.tensor([0.0]), torch.tensor([0.0, 2.0])) == pytest.approx(1.0)
    # A shift by c moves every sample by c.
    x = torch.randn(100, generator=torch.Generator().manual_seed(0))
    assert wasserstein_1d(x, x + 0.7) == pytest.approx(0.7)
    assert distribution_distance(x, x + 0.7) == pytest.approx(0.7)


def test_distribution_distance_jsd() -> None:
    agent = torch.tensor([0.0, 0.1, 0.9, 1.0])
    human = torch.tensor([0.0, 0.2, 0.3, 0.4])
    # 2 bins over [0, 1]: agent [2, 2], human [4, 0]: the same JSD as [1,0] vs [0.5,0.5]
    kl_p = math.log2(1 / 0.75)
    kl_q = 0.5 * math.log2(0.5 / 0.75) + 0.5 * math.log2(2.0)
    value = distribution_distance(agent, human, method="jsd", bins=2, value_range=(0.0, 1.0))
    assert value == pytest.approx(0.5 * (kl_p + kl_q))
    assert distribution_distance(agent, agent, method="jsd") == pytest.approx(0.0)
    with pytest.raises(ValueError, match="'wasserstein' or 'jsd'"):
        distribution_distance(agent, human, method="kl")
    with pytest.raises(ValueError, match="NaN"):
        distribution_distance(torch.tensor([float("nan")]), human)


def test_wilson_interval_by_hand() -> None:
    # 13 of 26, z = 1.959964: centre 0.5, margin z*sqrt(0.25/26 + z^2/(4*26^2)) / (1 + z^2/26)
    z = 1.959963984540054
    n, k = 26, 13
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    low, high = wilson_interval(k, n)
    assert low == pytest.approx(centre - half)
    assert high == pytest.approx(centre + half)
    # By hand: z^2/n = 0.14775, margin 0.20590 / 1.14775 = 0.17940
    assert (round(low, 4), round(high, 4)) == (0.3206, 0.6794)
    # Published: Newcombe (1998), Stat. Med. 17:857, example 81/263 -> 0.2553 to 0.3662
    low81, high81 = wilson_interval(81, 263)
    assert (round(low81, 4), round(high81, 4)) == (0.2553, 0.3662)
    # 0 of 10: low is exactly 0, high = z^2 / (n + z^2)
    low0, high0 = wilson_interval(0, 10)
    assert low0 == 0.0
    assert high0 == pytest.approx(z * z / (10 + z * z))
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(11, 10)
    with pytest.raises(ValueError, match="n must be"):
        wilson_interval(0, 0)
