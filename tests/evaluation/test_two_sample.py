"""The classifier two-sample test on synthetic episodes: calibration, power, splits by episode,
the interval, the p-value and bad input."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from hybrid_torchrl.evaluation import two_sample
from hybrid_torchrl.evaluation.two_sample import ClassifierTwoSampleTest, window_summaries


def _episodes(count: int, rest_share: float, seed: int, steps: int = 64) -> list[TensorDict]:
    """Episodes of a 3-number state and 5 discrete actions, action 2 taken at ``rest_share``."""
    generator = torch.Generator().manual_seed(seed)
    episodes = []
    for _ in range(count):
        action = torch.randint(5, (steps,), generator=generator)
        action[torch.rand(steps, generator=generator) < rest_share] = 2
        state = torch.randn(steps, 3, generator=generator)
        episodes.append(TensorDict({"state": state, "action": action}, [steps]))
    return episodes


def _test(**options) -> ClassifierTwoSampleTest:
    settings = {"n_actions": 5, "permutations": 19, "bootstrap": 300, **options}
    return ClassifierTwoSampleTest(16, **settings)


def test_the_same_source_stays_at_chance_and_its_interval_covers_it():
    result = _test().test(_episodes(30, 0.2, seed=1), _episodes(30, 0.2, seed=2))
    assert result.accuracy_low <= 0.5 <= result.accuracy_high
    assert result.p_value > 0.05
    low, high = result.identified_as_human_interval
    assert low <= 50.0 <= high
    assert result.identified_as_human_pct == pytest.approx(100.0 * (1.0 - result.accuracy))


def test_a_different_source_is_told_apart_with_the_smallest_p_value():
    result = _test().test(_episodes(30, 0.9, seed=1), _episodes(30, 0.2, seed=2))
    assert result.accuracy > 0.95 and result.identified_as_human_pct < 5.0
    assert result.p_value == pytest.approx(1 / 20)  # no permutation reaches it
    assert result.agent_labelled_human < 0.05 and result.reference_labelled_agent < 0.05


def test_identified_as_human_grows_with_the_share_of_human_like_episodes():
    human = _episodes(40, 0.2, seed=0)
    like, unlike = _episodes(40, 0.2, seed=3), _episodes(40, 0.9, seed=4)
    generator = torch.Generator().manual_seed(5)
    figures = []
    for share in (0.0, 0.25, 0.5, 0.75, 1.0):
        picks = torch.rand(40, generator=generator) < share
        mixture = [like[i] if pick else unlike[i] for i, pick in enumerate(picks.tolist())]
        figures.append(_test().test(mixture, human).identified_as_human_pct)
    assert figures == sorted(figures), figures
    assert figures[0] < 5.0 and 40.0 < figures[-1] < 60.0


def test_windows_are_summarised_by_hand():
    episode = _episodes(1, 0.0, seed=0, steps=20)[0]
    summaries, owner = window_summaries(
        [episode, _episodes(1, 0.0, seed=1, steps=8)[0]],  # the second is shorter than a window
        window=10,
        stride=5,
        max_windows_per_episode=None,
        feature_keys=("state",),
        action_key="action",
        n_actions=5,
    )
    assert summaries.shape == (3, 2 * 2 * (3 + 5)) and owner.tolist() == [0, 0, 0]
    steps = torch.cat([episode["state"], torch.nn.functional.one_hot(episode["action"], 5)], -1)
    steps = torch.cat([steps, torch.cat([torch.zeros_like(steps[:1]), steps.diff(dim=0)])], -1)
    first = steps[5:15]
    expected = torch.cat([first.mean(0), first.std(0, correction=0)])
    assert torch.allclose(summaries[1], expected, atol=1e-6)


def test_folds_keep_every_episode_on_one_side():
    label = torch.tensor([True] * 6 + [False] * 7)
    counts = torch.tensor([1.0, 2, 0, 1, 3, 1, 1, 0, 0, 2, 1, 1, 1])
    fold = two_sample._stratified_folds(label, counts, torch.Generator().manual_seed(0), 3)
    assert (fold[counts == 0] == -1).all()  # an episode not drawn is in no fold
    for value in (True, False):
        drawn = fold[(label == value) & (counts > 0)]
        assert sorted(drawn.bincount().tolist()) in ([1, 2, 2], [2, 2, 1], [1, 1, 2], [2, 1, 2])
    # Each fold's predictions, recomputed by hand from the other folds' windows only.
    agent, reference = _episodes(6, 0.5, seed=1), _episodes(7, 0.2, seed=2)
    (ax, ao), (rx, ro) = _test().summaries(agent), _test().summaries(reference)
    owner = torch.cat([ao, ro + len(agent)])
    ones = torch.ones(13, dtype=torch.double)
    fold = two_sample._stratified_folds(label, ones, torch.Generator().manual_seed(0), 3)
    inputs = torch.cat([ax, rx]).double()
    right = two_sample._Discriminant(inputs, owner, l2=1e-2).correct(label, ones, fold)
    std = inputs.std(0, correction=0)
    z = (inputs - inputs.mean(0)) / torch.where(std > 1e-6, std, torch.ones_like(std))
    z = torch.cat([z, torch.ones(len(z), 1, dtype=torch.double)], 1)
    window_label, window_fold = label[owner], fold[owner]
    by_hand = torch.zeros(13, dtype=torch.double)
    for k in range(3):
        train = window_fold != k
        y = window_label[train]
        target = torch.where(y, 1.0 / y.sum(), -1.0 / (~y).sum()).double()
        penalty = torch.full((z.shape[1],), 1e-2, dtype=torch.double)
        penalty[-1] = 1e-9
        gram = z[train].T @ z[train] / train.sum() + torch.diag(penalty)
        w = torch.linalg.solve(gram, z[train].T @ target / train.sum())
        held = ~train
        hit = ((z[held] @ w) > 0) == window_label[held]
        by_hand.index_add_(0, owner[held], hit.double())
    assert torch.equal(right, by_hand)


def test_a_resample_draws_two_distinct_episodes_of_each_class():
    # With two episodes a class, half of the plain draws repeat one episode; such a class fits
    # in one fold, and the fit that holds it out would learn from no episode of it.
    label = torch.tensor([True, True, False, False, False])
    generator = torch.Generator().manual_seed(0)
    for _ in range(200):
        counts = two_sample._resample_counts(label, generator)
        assert counts[label].sum() == 2 and counts[~label].sum() == 3
        assert (counts[label] > 0).sum() == 2 and (counts[~label] > 0).sum() >= 2
        fold = two_sample._stratified_folds(label, counts, generator, 5)
        assert int(fold.max()) + 1 == 2  # two folds, each with an episode of each class


def test_the_discriminant_by_hand():
    # One feature: agents at +1 (and one at +3), references at -1 (and one at -3). The balanced
    # ridge solution puts the threshold between the classes and labels every window right.
    x = torch.tensor([[1.0], [1.0], [3.0], [-1.0], [-1.0], [-3.0]])
    owner = torch.arange(6)
    label = torch.tensor([True, True, True, False, False, False])
    fold = torch.tensor([0, 1, 1, 0, 1, 1])
    ones = torch.ones(6, dtype=torch.double)
    model = two_sample._Discriminant(x, owner, l2=1e-2)
    assert model.correct(label, ones, fold).tolist() == [1.0] * 6
    assert model.correct(~label, ones, fold).tolist() == [1.0] * 6  # fitted on the opposite
    # Labels that do not follow the feature cannot all be right on held-out windows.
    mixed = torch.tensor([True, False, True, False, True, False])
    assert model.correct(mixed, ones, fold).sum() < 6
    # Weights: an episode drawn twice counts twice in the accuracy.
    right = torch.tensor([1.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    counts = torch.tensor([2.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert model.accuracy(label, counts, right) == pytest.approx(0.5 * (3 / 4 + 1.0))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"folds": 1}, "folds must be an int >= 2"),
        ({"permutations": -1}, "permutations must be an int >= 0"),
        ({"stride": 0}, "stride must be a positive int"),
        ({"l2": 0.0}, "l2 must be > 0"),
        ({"max_windows_per_episode": 0}, "max_windows_per_episode must be >= 1"),
        ({"feature_keys": (), "action_key": None}, "at least one of feature_keys"),
    ],
)
def test_bad_settings_are_refused(options, message):
    with pytest.raises(ValueError, match=message):
        _test(**options)


def test_too_few_episodes_are_refused_naming_the_side():
    with pytest.raises(ValueError, match="the agent side needs at least 2 episodes of >= 16"):
        _test().test(_episodes(1, 0.2, seed=0), _episodes(5, 0.2, seed=1))
    short = _episodes(5, 0.2, seed=0, steps=8)
    with pytest.raises(ValueError, match="the reference side needs at least 2"):
        _test().test(_episodes(5, 0.2, seed=0), short)
