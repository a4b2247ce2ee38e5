r"""A classifier two-sample test of human-likeness, one per agent (C2ST; Lopez-Paz & Oquab,
"Revisiting Classifier Two-Sample Tests", ICLR 2017).

For an agent A and the human(-proxy) reference data H, a fresh classifier learns to tell A's
windows from H's. If A plays like the people (or the proxy) behind H, no classifier can, and its
held-out accuracy stays at chance.

* **Windows.** Every ``window`` consecutive steps of an episode (one every ``stride`` steps, at
  most ``max_windows_per_episode`` of them, evenly spread) are summarised by the mean and the
  standard deviation over the window of each per-step input
  (:func:`~hybrid_torchrl.evaluation.judge.step_features`: the state, the action one-hot for
  discrete actions, and their changes from the previous step). A window's summary is what a
  person watching a clip sees: how often each action is taken, how jerky the play is, where the
  player tends to be.
* **Classifier.** A regularised linear discriminant on the standardised summaries: ridge
  regression of class-balanced targets (:math:`+1/n_A`, :math:`-1/n_H`), solved in closed form
  from per-episode sufficient statistics, so that a fit on any subset or resample of the
  episodes costs one small linear solve: that is what makes hundreds of refits (the interval,
  the permutations) cheap. A fixed, plain model keeps the test's power free of tuning.
* **Splits by episode.** Episodes, never windows, are dealt into ``folds`` folds, stratified by
  class; every episode is held out once, classified by the model fitted on the other folds.
  Overlapping windows of one episode therefore never sit on both sides of a split.
* **Accuracy** is the balanced held-out accuracy over windows,
  :math:`\tfrac12(\text{acc}_A + \text{acc}_H)`, chance 0.5 whatever the class sizes.
* **Interval.** A percentile bootstrap over episodes: each class's episodes are resampled with
  replacement and the whole cross-validation run again on the resample (an episode drawn twice
  stays in one fold), so that the interval holds the variation of the fits as well as of the
  episodes.
* **p-value.** A permutation test: the episodes' labels are shuffled (class sizes kept) and the
  cross-validation (same folds) run again, ``permutations`` times;
  :math:`p = (1 + \#\{\text{acc}_\pi \ge \text{acc}\}) / (1 + \text{permutations})`.
* **Identified as human.** :math:`100\,(1 - \text{accuracy}) = 100 \cdot \tfrac12(\text{share of
  A's windows labelled human} + \text{share of H's windows labelled A})`: about 50 for an agent the
  test cannot tell from H, 0 for one it always tells apart. Both error rates are averaged rather
  than the first reported alone, which would not be monotone in how human an agent is: an agent
  playing three episodes in four as the proxy and one as the RL teacher would have 75 % of its
  windows labelled human, more than the proxy itself (about 50 %).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor

from hybrid_torchrl.evaluation.judge import NestedKey, step_features

__all__ = ["ClassifierTwoSampleTest", "TwoSampleResult", "window_summaries"]


@dataclass(frozen=True)
class TwoSampleResult:
    """What one agent-vs-reference test found.

    Attributes:
        accuracy: balanced held-out accuracy (chance 0.5).
        accuracy_low: lower end of its 95 % bootstrap interval (over episodes).
        accuracy_high: upper end of that interval.
        p_value: permutation-test p-value of "the classifier does better than chance".
        agent_labelled_human: share of the agent's held-out windows labelled human.
        reference_labelled_agent: share of the reference's held-out windows labelled agent.
        agent_episodes: episodes of the agent that gave at least one window.
        reference_episodes: the same for the reference.
        agent_windows: windows of the agent.
        reference_windows: windows of the reference.
        folds: cross-validation folds.
        permutations: label permutations of the p-value.
        seed: seed of the folds, the bootstrap and the permutations.
    """

    accuracy: float
    accuracy_low: float
    accuracy_high: float
    p_value: float
    agent_labelled_human: float
    reference_labelled_agent: float
    agent_episodes: int
    reference_episodes: int
    agent_windows: int
    reference_windows: int
    folds: int
    permutations: int
    seed: int

    @property
    def identified_as_human_pct(self) -> float:
        """``100 * (1 - accuracy)``: about 50 for an agent the test cannot tell from the human
        data, 0 for one it always tells apart."""
        return 100.0 * (1.0 - self.accuracy)

    @property
    def identified_as_human_interval(self) -> tuple[float, float]:
        """The 95 % interval of :attr:`identified_as_human_pct`."""
        return 100.0 * (1.0 - self.accuracy_high), 100.0 * (1.0 - self.accuracy_low)

    def to_dict(self) -> dict[str, Any]:
        low, high = self.identified_as_human_interval
        return {
            **asdict(self),
            "identified_as_human_pct": self.identified_as_human_pct,
            "identified_as_human_low": low,
            "identified_as_human_high": high,
        }


def window_summaries(
    episodes: Sequence[TensorDictBase],
    *,
    window: int,
    stride: int,
    max_windows_per_episode: int | None,
    feature_keys: Sequence[NestedKey],
    action_key: NestedKey | None,
    n_actions: int | None,
) -> tuple[Tensor, Tensor]:
    """The summary of every window of ``episodes`` and the index of the episode it came from.

    Returns:
        ``(summaries [N, 2F], episode [N])``: per window, the mean then the standard deviation
        over its steps of each of the ``F`` per-step inputs; episodes shorter than ``window``
        give no window.
    """
    summaries, owners = [], []
    for index, episode in enumerate(episodes):
        if episode.batch_size[0] < window:
            continue
        steps = step_features(
            episode, feature_keys=feature_keys, action_key=action_key, n_actions=n_actions
        )
        windows = steps.unfold(0, window, stride)  # [W, F, window]
        if max_windows_per_episode is not None and windows.shape[0] > max_windows_per_episode:
            keep = torch.linspace(0, windows.shape[0] - 1, max_windows_per_episode).round().long()
            windows = windows[keep]
        summaries.append(torch.cat([windows.mean(-1), windows.std(-1, correction=0)], dim=-1))
        owners.append(torch.full((windows.shape[0],), index, dtype=torch.long))
    if not summaries:
        lengths = [episode.batch_size[0] for episode in episodes]
        raise ValueError(
            f"no episode has the {window} steps a window needs (got {len(episodes)} episodes, "
            f"longest {max(lengths, default=0)} steps)"
        )
    return torch.cat(summaries), torch.cat(owners)


class ClassifierTwoSampleTest:
    """Tests whether an agent's play can be told from the reference (human) play.

    Args:
        window: steps per window.
        feature_keys: keys of the per-step state (``("state",)``; empty for actions only).
        action_key: key of the action.
        n_actions: discrete action count, or ``None`` for continuous actions.
        stride: steps between window starts (default ``window // 2``).
        max_windows_per_episode: windows kept per episode, evenly spread (long episodes would
            otherwise outweigh short ones and slow the test down); ``None`` keeps all.
        folds: cross-validation folds (fewer when a class has fewer episodes; at least 2).
        permutations: label permutations for the p-value (0: no p-value, ``nan``).
        bootstrap: bootstrap resamples for the interval.
        l2: weight of the discriminant's L2 penalty (on standardised inputs).
        seed: seed of the folds, the bootstrap and the permutations.

    Examples:
        Toy play: the reference takes action 0 one step in four and actions 1-3 otherwise; an
        agent playing the same way cannot be told apart, one always taking action 0 can.

        >>> import torch
        >>> from tensordict import TensorDict
        >>> g = torch.Generator().manual_seed(0)
        >>> def episodes(n, share_of_action_0):
        ...     def one():
        ...         first = torch.rand(64, generator=g) < share_of_action_0
        ...         action = torch.where(first, 0, torch.randint(1, 4, (64,), generator=g))
        ...         return TensorDict({"state": torch.randn(64, 2, generator=g), "action": action},
        ...                           [64])
        ...     return [one() for _ in range(n)]
        >>> human = episodes(10, 0.25)
        >>> c2st = ClassifierTwoSampleTest(window=16, n_actions=4, permutations=19, bootstrap=50)
        >>> alike = c2st.test(episodes(10, 0.25), human)
        >>> alike.p_value > 0.05, alike.identified_as_human_pct > 25
        (True, True)
        >>> machine = c2st.test(episodes(10, 1.0), human)
        >>> machine.identified_as_human_pct, machine.p_value  # told apart: 1 / (1 + 19)
        (0.0, 0.05)
    """

    def __init__(
        self,
        window: int = 16,
        *,
        feature_keys: Sequence[NestedKey] = ("state",),
        action_key: NestedKey | None = "action",
        n_actions: int | None = None,
        stride: int | None = None,
        max_windows_per_episode: int | None = 64,
        folds: int = 5,
        permutations: int = 99,
        bootstrap: int = 200,
        l2: float = 1e-2,
        seed: int = 0,
    ) -> None:
        for name, value, low in (
            ("window", window, 1),
            ("folds", folds, 2),
            ("permutations", permutations, 0),
            ("bootstrap", bootstrap, 1),
        ):
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
        stride = max(1, window // 2) if stride is None else stride
        if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
            raise ValueError(f"stride must be a positive int, got {stride!r}")
        if max_windows_per_episode is not None and max_windows_per_episode < 1:
            raise ValueError(
                f"max_windows_per_episode must be >= 1 or None, got {max_windows_per_episode!r}"
            )
        if not l2 > 0:
            raise ValueError(f"l2 must be > 0, got {l2!r}")
        if not tuple(feature_keys) and action_key is None:
            raise ValueError("the test needs at least one of feature_keys and action_key")
        self.window = window
        self.stride = stride
        self.max_windows_per_episode = max_windows_per_episode
        self.feature_keys = tuple(feature_keys)
        self.action_key = action_key
        self.n_actions = n_actions
        self.folds = folds
        self.permutations = permutations
        self.bootstrap = bootstrap
        self.l2 = l2
        self.seed = seed

    def summaries(self, episodes: Sequence[TensorDictBase]) -> tuple[Tensor, Tensor]:
        """:func:`window_summaries` with this test's settings."""
        return window_summaries(
            episodes,
            window=self.window,
            stride=self.stride,
            max_windows_per_episode=self.max_windows_per_episode,
            feature_keys=self.feature_keys,
            action_key=self.action_key,
            n_actions=self.n_actions,
        )

    def test(
        self, agent: Sequence[TensorDictBase], reference: Sequence[TensorDictBase]
    ) -> TwoSampleResult:
        """Runs the test of ``agent``'s episodes against the ``reference`` episodes.

        Args:
            agent: the agent's episodes (TensorDicts with batch ``[T]``), at least 2 with a
                window.
            reference: the human(-proxy) episodes, at least 2 with a window.

        Raises:
            ValueError: a side has fewer than 2 episodes of ``window`` steps.
        """
        sides = []
        for name, episodes in (("agent", agent), ("reference", reference)):
            long_enough = [e for e in episodes if e.batch_size[0] >= self.window]
            if len(long_enough) < 2:
                raise ValueError(
                    f"the {name} side needs at least 2 episodes of >= {self.window} steps, got "
                    f"{len(long_enough)}"
                )
            sides.append(self.summaries(long_enough))
        (agent_x, agent_owner), (reference_x, reference_owner) = sides
        n_agent = int(agent_owner.max()) + 1
        owner = torch.cat([agent_owner, reference_owner + n_agent])  # one index per episode
        label = torch.cat(
            [torch.ones(n_agent), torch.zeros(int(reference_owner.max()) + 1)]
        ).bool()  # per episode, True = agent
        model = _Discriminant(torch.cat([agent_x, reference_x]), owner, self.l2)
        folds = min(self.folds, n_agent, len(label) - n_agent)
        generator = torch.Generator().manual_seed(self.seed)
        ones = torch.ones(len(label), dtype=torch.double)

        fold = _stratified_folds(label, ones, generator, folds)
        right = model.correct(label, ones, fold)
        accuracy = model.accuracy(label, ones, right)
        # The interval resamples episodes within each class and runs the whole cross-validation
        # on each resample, so that it holds the fits' variation as well as the episodes'.
        resampled = []
        for _ in range(self.bootstrap):
            counts = _resample_counts(label, generator)
            draw_fold = _stratified_folds(label, counts, generator, folds)
            resampled.append(model.accuracy(label, counts, model.correct(label, counts, draw_fold)))
        low, high = (
            torch.quantile(torch.tensor(resampled, dtype=torch.double), q).item()
            for q in (0.025, 0.975)
        )
        exceed = 0
        for _ in range(self.permutations):
            shuffled = label[torch.randperm(len(label), generator=generator)]
            permuted = model.accuracy(shuffled, ones, model.correct(shuffled, ones, fold))
            exceed += permuted >= accuracy
        p_value = (1 + exceed) / (1 + self.permutations) if self.permutations else math.nan
        windows = model.windows
        agent_rate = (right[label].sum() / windows[label].sum()).item()
        reference_rate = (right[~label].sum() / windows[~label].sum()).item()
        return TwoSampleResult(
            accuracy=accuracy,
            accuracy_low=low,
            accuracy_high=high,
            p_value=p_value,
            agent_labelled_human=1.0 - agent_rate,
            reference_labelled_agent=1.0 - reference_rate,
            agent_episodes=n_agent,
            reference_episodes=len(label) - n_agent,
            agent_windows=len(agent_x),
            reference_windows=len(reference_x),
            folds=folds,
            permutations=self.permutations,
            seed=self.seed,
        )


def _stratified_folds(
    label: Tensor,
    counts: Tensor,
    generator: torch.Generator,
    folds: int | None = None,
) -> Tensor:
    """A fold per episode: each class's drawn episodes (``counts > 0``) shuffled and dealt
    round-robin, so that an episode drawn twice sits in one fold; ``-1`` for the others. There
    are ``folds`` folds (default 5), fewer when a class has fewer distinct episodes drawn."""
    fold = torch.full((len(label),), -1, dtype=torch.long)
    drawn = counts > 0
    folds = min(folds or 5, int((drawn & label).sum()), int((drawn & ~label).sum()))
    for value in (True, False):
        members = torch.nonzero((label == value) & drawn).squeeze(-1)
        members = members[torch.randperm(len(members), generator=generator)]
        fold[members] = torch.arange(len(members)) % folds
    return fold


def _resample_counts(label: Tensor, generator: torch.Generator) -> Tensor:
    """How often each episode is drawn when each class's episodes are resampled with
    replacement.

    A class whose draws hit a single distinct episode is drawn again: its one episode would
    sit in one fold, and the fit that holds that fold out would have no episode of the class to
    learn from (with two episodes in a class, half of the draws are such)."""
    counts = torch.zeros(len(label), dtype=torch.double)
    for value in (True, False):
        members = torch.nonzero(label == value).squeeze(-1)
        while True:
            draws = members[torch.randint(len(members), (len(members),), generator=generator)]
            if len(members) < 2 or bool((draws != draws[0]).any()):
                break
        counts.index_add_(0, draws, torch.ones(len(draws), dtype=torch.double))
    return counts


class _Discriminant:
    """A class-balanced ridge discriminant over window summaries, refitted cheaply on any
    weighting of the episodes.

    The summaries are standardised once over all windows (no labels are used), an intercept
    column added, and each episode's Gram matrix ``Z_e'Z_e`` and column sums ``Z_e'1`` kept. A fit
    on episodes drawn ``c_e`` times with labels ``y_e`` is then
    ``w = (sum_e c_e Z_e'Z_e / n + l2 I)^-1 sum_e c_e t_e Z_e'1 / n`` with the targets
    ``t_e = +1 / n_agent`` for agent windows and ``-1 / n_reference`` for reference windows, so that
    both classes weigh the same; a window is called agent when ``z'w > 0``.
    """

    def __init__(self, inputs: Tensor, owner: Tensor, l2: float) -> None:
        x = inputs.double()
        std = x.std(0, correction=0)
        std = torch.where(std > 1e-6, std, torch.ones_like(std))  # constant inputs
        z = torch.cat([(x - x.mean(0)) / std, torch.ones(len(x), 1, dtype=torch.double)], 1)
        episodes = int(owner.max()) + 1
        self.z, self.owner = z, owner
        self.windows = torch.bincount(owner, minlength=episodes).double()
        self.sums = torch.zeros(episodes, z.shape[1], dtype=torch.double).index_add_(0, owner, z)
        self.grams = torch.stack([z[owner == e].T @ z[owner == e] for e in range(episodes)])
        self.penalty = torch.full((z.shape[1],), l2, dtype=torch.double)
        self.penalty[-1] = 1e-9  # the intercept is not shrunk

    def correct(self, label: Tensor, counts: Tensor, fold: Tensor) -> Tensor:
        """Per episode: how many of its windows the fit without its fold labels right."""
        right = torch.zeros(len(label), dtype=torch.double)
        window_label = label[self.owner]
        folds = torch.arange(int(fold.max()) + 1)
        # Row k: each episode's weight in the fit that holds out fold k. All folds' Gram sums
        # come from one product, which reads the episodes' Gram matrices once instead of once
        # per fold (they are the bulk of the memory this touches).
        weight = counts * ((fold != folds[:, None]) & (fold >= 0))  # [K, E]
        windows = weight * self.windows
        n = windows.sum(1, keepdim=True)
        target = torch.where(
            label,
            1.0 / (windows * label).sum(1, keepdim=True).clamp(min=1),
            -1.0 / (windows * ~label).sum(1, keepdim=True).clamp(min=1),
        )
        size = self.grams.shape[-1]
        gram = (weight @ self.grams.reshape(len(label), -1)).reshape(-1, size, size)
        gram = gram / n[:, :, None] + torch.diag(self.penalty)
        rhs = (weight * target) @ self.sums / n
        for k in folds.tolist():
            w = torch.linalg.solve(gram[k], rhs[k])
            held = (fold == k)[self.owner]
            agent = (self.z[held] @ w) > 0
            right.index_add_(0, self.owner[held], (agent == window_label[held]).double())
        return right

    def accuracy(self, label: Tensor, counts: Tensor, right: Tensor) -> float:
        """The balanced accuracy of episodes weighted by ``counts``."""
        rates = [
            (counts * right)[mask].sum() / (counts * self.windows)[mask].sum()
            for mask in (label, ~label)
        ]
        return 0.5 * (rates[0] + rates[1]).item()
