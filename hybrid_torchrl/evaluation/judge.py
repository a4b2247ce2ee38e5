"""An automatic judge: a classifier that tells human(-proxy) play from machine play.

The paper's sensitivity test asks people to label short clips "human" or "machine". The judge
does the same on short windows of a trajectory: ``window`` consecutive steps of
(features, action). It is trained on a human source and a machine source that are both disjoint
from the agent under test (for example human-proxy episodes vs DQN episodes), reports its own
held-out accuracy so that a judge that learnt nothing is visible, and then scores an agent as the
percentage of its windows classified human (:meth:`TrajectoryJudge.identified_as_human_pct`).

Episodes are given as a list of TensorDicts (batch ``[T]``, one per episode), as an object with
``.td`` and ``.episodes`` (an :class:`hybrid_torchrl.data.ExpertDataset`), or as the path of an
ExpertDataset folder.

Examples:
    Toy sources: the "human" presses any of 4 keys at random, the "machine" always the first.

    >>> import torch
    >>> from tensordict import TensorDict
    >>> g = torch.Generator().manual_seed(0)
    >>> def episodes(n, actions):
    ...     return [TensorDict({"state": torch.randn(64, 2, generator=g), "action": actions(64)},
    ...                        [64]) for _ in range(n)]
    >>> def human(steps):
    ...     return torch.randint(4, (steps,), generator=g)
    >>> def machine(steps):
    ...     return torch.zeros(steps, dtype=torch.long)
    >>> judge = TrajectoryJudge(window=16, feature_keys=("state",), n_actions=4)
    >>> report = judge.fit(episodes(8, human), episodes(8, machine), seed=0, epochs=20)
    >>> report.heldout_accuracy
    1.0
    >>> judge.identified_as_human_pct(episodes(4, human))
    100.0
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn
from torchrl.modules import MLP

from hybrid_torchrl.data import ExpertDataset

__all__ = ["JudgeReport", "TrajectoryJudge", "as_episodes", "step_features"]

NestedKey = str | tuple[str, ...]
Episodes = Sequence[TensorDictBase] | Any | str | os.PathLike


def as_episodes(source: Episodes) -> list[TensorDictBase]:
    """Turns the accepted episode containers into a list of per-episode TensorDicts.

    Args:
        source: a list/tuple of TensorDicts with batch ``[T]``; an object with ``.td`` (batch =
            transitions) and ``.episodes`` (list of ``(start, end)`` pairs, ``end`` exclusive),
            such as an ``ExpertDataset``; or the path of an ExpertDataset folder.

    Returns:
        One TensorDict per episode (views into the dataset, not copies).
    """
    if isinstance(source, str | os.PathLike):
        source = ExpertDataset.open(source)
    if hasattr(source, "td") and hasattr(source, "episodes"):
        td = source.td
        return [td[int(start) : int(end)] for start, end in source.episodes]
    if isinstance(source, TensorDictBase):
        raise ValueError(
            "got a single TensorDict: pass a list of per-episode TensorDicts (batch [T] each)"
        )
    if not isinstance(source, Sequence):
        raise ValueError(
            "episodes must be a list of TensorDicts, an ExpertDataset or a dataset path, "
            f"got {type(source).__name__}"
        )
    episodes = list(source)
    for index, episode in enumerate(episodes):
        if not isinstance(episode, TensorDictBase) or episode.batch_dims != 1:
            raise ValueError(
                f"episode {index} must be a TensorDict with batch [T], got "
                f"{type(episode).__name__} with batch "
                f"{getattr(episode, 'batch_size', 'n/a')}"
            )
    return episodes


def step_features(
    episode: TensorDictBase,
    *,
    feature_keys: Sequence[NestedKey],
    action_key: NestedKey | None,
    n_actions: int | None,
    differences: bool = True,
) -> Tensor:
    """Per-step inputs of one episode, as the judges read it.

    Args:
        episode: TensorDict with batch ``[T]``.
        feature_keys: keys whose values describe the state at each step (flattened).
        action_key: key of the action, or ``None`` to leave it out.
        n_actions: discrete action count (indices ``[T]`` or one-hot ``[T, n_actions]`` are
            one-hot encoded), or ``None`` for continuous actions (flattened as they are).
        differences: also give each step's change from the previous step (zeros at the first).

    Returns:
        ``[T, F]`` float tensor: the features, then the action encoding, then (with
        ``differences``) the change of each of those from the previous step.
    """
    steps = episode.batch_size[0]
    parts = []
    for key in feature_keys:
        if key not in episode.keys(include_nested=True):
            raise ValueError(
                f"feature key {key!r} not in episode (keys: "
                f"{sorted(map(str, episode.keys(include_nested=True, leaves_only=True)))})"
            )
        parts.append(episode.get(key).reshape(steps, -1).float())
    if action_key is not None:
        if action_key not in episode.keys(include_nested=True):
            raise ValueError(f"action key {action_key!r} not in episode")
        parts.append(_encode_action(episode.get(action_key), steps, n_actions))
    features = torch.cat(parts, dim=-1)
    if not differences:
        return features
    change = torch.cat([torch.zeros_like(features[:1]), features[1:] - features[:-1]])
    return torch.cat([features, change], dim=-1)


def _encode_action(action: Tensor, steps: int, n_actions: int | None) -> Tensor:
    if n_actions is None:
        return action.reshape(steps, -1).float()
    if action.ndim == 2 and action.shape[-1] == n_actions and n_actions > 1:
        return action.float()  # already one-hot
    index = action.reshape(steps).long()
    if bool((index < 0).any()) or bool((index >= n_actions).any()):
        raise ValueError(
            f"discrete actions must lie in [0, {n_actions - 1}], got range "
            f"[{index.min().item()}, {index.max().item()}]"
        )
    return nn.functional.one_hot(index, n_actions).float()


@dataclass(frozen=True)
class JudgeReport:
    """What :meth:`TrajectoryJudge.fit` learnt, measured on held-out episodes.

    Attributes:
        heldout_accuracy: balanced accuracy on the held-out episodes' windows (mean of the
            per-class accuracies, so chance is 0.5 whatever the class sizes). Near 0.5 means the
            judge cannot tell the two sources apart and its verdicts on agents mean nothing.
        heldout_accuracy_human: fraction of held-out human windows classified human.
        heldout_accuracy_machine: fraction of held-out machine windows classified machine.
        train_accuracy: balanced accuracy on the training windows (a gap to the held-out value
            means over-fitting).
        n_train_windows: ``(human, machine)`` training windows.
        n_test_windows: ``(human, machine)`` held-out windows.
        n_train_episodes: ``(human, machine)`` training episodes.
        n_test_episodes: ``(human, machine)`` held-out episodes.
        final_loss: mean training loss of the last epoch.
        epochs: epochs trained.
        seed: seed of the split, initialisation and batch order.
    """

    heldout_accuracy: float
    heldout_accuracy_human: float
    heldout_accuracy_machine: float
    train_accuracy: float
    n_train_windows: tuple[int, int]
    n_test_windows: tuple[int, int]
    n_train_episodes: tuple[int, int]
    n_test_episodes: tuple[int, int]
    final_loss: float
    epochs: int
    seed: int

    def is_better_than_chance(self, threshold: float = 0.6) -> bool:
        """Whether the held-out balanced accuracy reaches ``threshold`` (chance is 0.5)."""
        return self.heldout_accuracy >= threshold

    def to_dict(self) -> dict[str, Any]:
        """The report as a JSON-ready dict."""
        return asdict(self)


@contextlib.contextmanager
def _threads(count: int | None) -> Iterator[None]:
    """Runs the block with ``count`` intra-op threads (``None``: leave torch's setting)."""
    if count is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class _WindowClassifier(nn.Module):
    """1-D convolutions over time, pooled over the window, then torchrl's MLP head -> one logit.

    Convolutions share their weights across time, so a pattern (an action flip, a jerk of the
    wheel) is recognised wherever it happens in the window: with the few hundred windows a
    recording gives, a flat MLP over the whole window memorises instead.
    """

    def __init__(self, features: int, hidden: int, window: int) -> None:
        super().__init__()
        kernel = min(3, window)
        self.conv = nn.Sequential(
            nn.Conv1d(features, hidden, kernel_size=kernel, padding=kernel // 2),
            nn.ReLU(),
            nn.Conv1d(hidden, hidden, kernel_size=kernel, padding=kernel // 2),
            nn.ReLU(),
        )
        # Mean and max over time: how often a pattern occurs and whether it occurs at all.
        self.head = MLP(
            in_features=2 * hidden, out_features=1, num_cells=[hidden], activation_class=nn.ReLU
        )

    def forward(self, windows: Tensor) -> Tensor:
        """Logits ``[N, 1]`` (positive = human) of windows ``[N, window, F]``."""
        hidden = self.conv(windows.transpose(1, 2))
        return self.head(torch.cat([hidden.mean(-1), hidden.amax(-1)], dim=-1))


class TrajectoryJudge:
    """A classifier of windows of ``window`` consecutive (features, action) steps: human or machine.

    Each step contributes the flattened ``feature_keys`` entries and the action (one-hot over
    ``n_actions`` for discrete actions, the flattened float action for continuous ones). Inputs
    are standardised with the training windows' per-feature mean and standard deviation. The
    network is two 1-D convolutions over time, mean- and max-pooled, then torchrl's
    :class:`~torchrl.modules.MLP`; its output is a logit, positive = human.

    Train/test splits are made per episode, never per window: overlapping windows of one episode
    on both sides would let the judge recognise the episode instead of the behaviour.

    Args:
        window: steps per window (the paper's clips are 15 s; 16 steps is about 1 s at 15 FPS).
        feature_keys: TensorDict keys whose values describe the state at each step.
        action_key: key of the action.
        n_actions: number of discrete actions (actions stored as indices ``[T]`` or one-hot
            ``[T, n_actions]``), or ``None`` for continuous actions.
        stride: steps between the starts of consecutive windows (default ``window // 2``).
        differences: each step also carries its change from the previous step of the episode
            (zeros at the first step). Jerks and action flips are then first-order inputs rather
            than something the network must learn to compute, which on a few hundred windows made
            the held-out accuracy less dependent on the seed; the per-episode offsets of the
            features matter less.
        hidden: channels of the convolutions and width of the MLP's hidden layer.
        lr: Adam learning rate.
        batch_size: windows per gradient step.
        weight_decay: Adam weight decay.
        num_threads: torch intra-op threads while training and scoring, restored afterwards.
            The network is tiny, so one thread is fastest: on a busy 2-core machine two threads
            made each convolution about 25 times slower. ``None`` keeps torch's setting.
    """

    def __init__(
        self,
        window: int = 16,
        *,
        feature_keys: Sequence[NestedKey] = ("state",),
        action_key: NestedKey | None = "action",
        n_actions: int | None = None,
        stride: int | None = None,
        differences: bool = True,
        hidden: int = 64,
        lr: float = 1e-3,
        batch_size: int = 64,
        weight_decay: float = 1e-4,
        num_threads: int | None = 1,
    ) -> None:
        if not isinstance(window, int) or window < 1:
            raise ValueError(f"window must be a positive int, got {window!r}")
        if stride is None:
            stride = max(1, window // 2)
        if not isinstance(stride, int) or stride < 1:
            raise ValueError(f"stride must be a positive int, got {stride!r}")
        if n_actions is not None and (not isinstance(n_actions, int) or n_actions < 2):
            raise ValueError(f"n_actions must be an int >= 2 or None, got {n_actions!r}")
        feature_keys = tuple(feature_keys)
        if not feature_keys and action_key is None:
            raise ValueError("the judge needs at least one of feature_keys and action_key")
        for name, value in (("hidden", hidden), ("batch_size", batch_size)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not lr > 0:
            raise ValueError(f"lr must be > 0, got {lr}")
        self.window = window
        self.stride = stride
        self.differences = differences
        self.feature_keys = feature_keys
        self.action_key = action_key
        self.n_actions = n_actions
        self.hidden = hidden
        self.lr = lr
        self.batch_size = batch_size
        self.weight_decay = weight_decay
        self.num_threads = num_threads
        self.network: nn.Module | None = None
        self.report: JudgeReport | None = None
        self._mean: Tensor | None = None
        self._std: Tensor | None = None

    # -- windows --------------------------------------------------------------------------------

    def step_features(self, episode: TensorDictBase) -> Tensor:
        """Per-step inputs of one episode (:func:`step_features` with this judge's settings)."""
        return step_features(
            episode,
            feature_keys=self.feature_keys,
            action_key=self.action_key,
            n_actions=self.n_actions,
            differences=self.differences,
        )

    def windows(self, episodes: Episodes) -> Tensor:
        """All windows of the given episodes (episodes shorter than ``window`` give none).

        Args:
            episodes: see :func:`as_episodes`.

        Returns:
            ``[N, window, F]`` float tensor.
        """
        return self._windows(as_episodes(episodes))

    def _windows(self, episodes: list[TensorDictBase]) -> Tensor:
        chunks = []
        width = None
        for episode in episodes:
            if episode.batch_size[0] < self.window:
                continue
            steps = self.step_features(episode)
            if width is not None and steps.shape[-1] != width:
                raise ValueError(
                    f"episodes have different feature sizes: {width} and {steps.shape[-1]}"
                )
            width = steps.shape[-1]
            # unfold: [T, F] -> [N, F, window]
            chunks.append(steps.unfold(0, self.window, self.stride).transpose(1, 2))
        if not chunks:
            lengths = [episode.batch_size[0] for episode in episodes]
            raise ValueError(
                f"no episode has the {self.window} steps a window needs "
                f"(got {len(episodes)} episodes, longest {max(lengths, default=0)} steps)"
            )
        return torch.cat(chunks)

    # -- training -------------------------------------------------------------------------------

    def fit(
        self,
        human_episodes: Episodes,
        machine_episodes: Episodes,
        *,
        seed: int = 0,
        epochs: int = 20,
        test_fraction: float = 0.2,
    ) -> JudgeReport:
        """Trains the judge and measures it on held-out episodes of both sources.

        Args:
            human_episodes: episodes of the human (or human-proxy) source, at least 2.
            machine_episodes: episodes of a machine source, at least 2, from an agent other than
                the ones the judge will score.
            seed: seed of the episode split, initialisation and batch order.
            epochs: passes over the training windows.
            test_fraction: fraction of each source's episodes held out (at least one episode
                each side).

        Returns:
            The :class:`JudgeReport`, also kept as ``self.report``.
        """
        with _threads(self.num_threads):
            return self._fit(human_episodes, machine_episodes, seed, epochs, test_fraction)

    def _fit(
        self,
        human_episodes: Episodes,
        machine_episodes: Episodes,
        seed: int,
        epochs: int,
        test_fraction: float,
    ) -> JudgeReport:
        if not 0.0 < test_fraction < 1.0:
            raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
        if not isinstance(epochs, int) or epochs < 1:
            raise ValueError(f"epochs must be a positive int, got {epochs!r}")
        generator = torch.Generator().manual_seed(seed)
        splits = {}
        for label, source in (("human", human_episodes), ("machine", machine_episodes)):
            episodes = [e for e in as_episodes(source) if e.batch_size[0] >= self.window]
            if len(episodes) < 2:
                raise ValueError(
                    f"{label}_episodes needs at least 2 episodes of >= {self.window} steps "
                    f"(one to train on, one to hold out), got {len(episodes)}"
                )
            order = torch.randperm(len(episodes), generator=generator).tolist()
            n_test = min(len(episodes) - 1, max(1, round(test_fraction * len(episodes))))
            test = [episodes[i] for i in order[:n_test]]
            train = [episodes[i] for i in order[n_test:]]
            splits[label] = (self._windows(train), self._windows(test), len(train), len(test))

        train_h, test_h, train_eps_h, test_eps_h = splits["human"]
        train_m, test_m, train_eps_m, test_eps_m = splits["machine"]
        inputs = torch.cat([train_h, train_m])
        labels = torch.cat([torch.ones(len(train_h)), torch.zeros(len(train_m))])
        flat = inputs.reshape(-1, inputs.shape[-1])
        self._mean = flat.mean(0)
        # Constant inputs (an action never taken) would divide by zero.
        std = flat.std(0).nan_to_num(0.0)
        self._std = torch.where(std > 1e-6, std, torch.ones_like(std))

        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.network = _WindowClassifier(inputs.shape[-1], self.hidden, self.window)
        optimizer = torch.optim.Adam(
            self.network.parameters(), lr=self.lr, weight_decay=self.weight_decay
        )
        # Balance the classes so that a majority-class guess is not rewarded.
        loss_fn = nn.BCEWithLogitsLoss(pos_weight=torch.tensor(len(train_m) / len(train_h)))
        normalised = self._normalise(inputs)
        final_loss = math.nan
        self.network.train()
        for _ in range(epochs):
            order = torch.randperm(len(normalised), generator=generator)
            total, count = 0.0, 0
            for start in range(0, len(order), self.batch_size):
                batch = order[start : start + self.batch_size]
                logits = self.network(normalised[batch]).squeeze(-1)
                loss = loss_fn(logits, labels[batch])
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
                total += loss.item() * len(batch)
                count += len(batch)
            final_loss = total / count
        self.network.eval()

        def balanced(human: Tensor, machine: Tensor) -> tuple[float, float, float]:
            acc_h = (self._logits(human) > 0).double().mean().item()
            acc_m = (self._logits(machine) <= 0).double().mean().item()
            return 0.5 * (acc_h + acc_m), acc_h, acc_m

        heldout, heldout_h, heldout_m = balanced(test_h, test_m)
        train_acc, _, _ = balanced(train_h, train_m)
        self.report = JudgeReport(
            heldout_accuracy=heldout,
            heldout_accuracy_human=heldout_h,
            heldout_accuracy_machine=heldout_m,
            train_accuracy=train_acc,
            n_train_windows=(len(train_h), len(train_m)),
            n_test_windows=(len(test_h), len(test_m)),
            n_train_episodes=(train_eps_h, train_eps_m),
            n_test_episodes=(test_eps_h, test_eps_m),
            final_loss=final_loss,
            epochs=epochs,
            seed=seed,
        )
        return self.report

    # -- scoring --------------------------------------------------------------------------------

    def _normalise(self, windows: Tensor) -> Tensor:
        return (windows - self._mean) / self._std

    def _logits(self, windows: Tensor) -> Tensor:
        if self.network is None:
            raise ValueError("the judge is not trained: call fit(...) first")
        if windows.shape[-1] != self._mean.shape[0]:
            raise ValueError(
                f"windows have {windows.shape[-1]} features per step, the judge was trained on "
                f"{self._mean.shape[0]}"
            )
        with torch.no_grad(), _threads(self.num_threads):
            return self.network(self._normalise(windows)).squeeze(-1)

    def human_probability(self, episodes: Episodes) -> Tensor:
        """Probability that each window of ``episodes`` is human play.

        Args:
            episodes: see :func:`as_episodes`.

        Returns:
            ``[N]`` probabilities, one per window.
        """
        return torch.sigmoid(self._logits(self.windows(episodes)))

    def identified_as_human_pct(self, episodes: Episodes) -> float:
        """Percentage of an agent's windows that the judge classifies as human.

        The automatic counterpart of the paper's "identified as human (%)". Read it together with
        ``self.report.heldout_accuracy``: a judge near 50% held-out accuracy says nothing.

        Args:
            episodes: the agent's evaluation episodes, see :func:`as_episodes`.

        Returns:
            A percentage in ``[0, 100]``.
        """
        return 100.0 * (self._logits(self.windows(episodes)) > 0).double().mean().item()

    def score_agents(self, agents: dict[str, Episodes]) -> dict[str, float]:
        """:meth:`identified_as_human_pct` for each named agent.

        Args:
            agents: agent name -> its episodes.

        Returns:
            Agent name -> percentage of its windows identified as human.
        """
        return {name: self.identified_as_human_pct(episodes) for name, episodes in agents.items()}
