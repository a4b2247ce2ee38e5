"""The human-likeness judge of one run folder: trained on recorded data, applied to rollouts.

A :class:`~hybrid_torchrl.evaluation.judge.TrajectoryJudge` is trained to tell the run's
human(-proxy) demonstrations (``data/human_proxy`` or ``data/human``) from its DQN teacher's
demonstrations (``data/rl_expert``). Both datasets were recorded before evaluation, in games of
their own, so they are disjoint from the evaluation rollouts (``rollouts/<agent>/``) that the
judge then scores: ``identified_as_human_pct`` is the percentage of an agent's evaluation windows
that the judge classifies as human(-proxy). Its own held-out accuracy (on episodes of the two
training datasets that it never trained on) is reported with it, so that a judge that learnt
nothing shows.

The judge reads each step's compact state vector and action. The Apple game keeps the state
under ``"state"`` both in ``data/*`` (where ``"observation"`` holds the students' frames) and in
``rollouts/<agent>/`` (which keep no frames). A dataset may store it under another key and name
that key in its metadata (``user_metadata["state_key"]``; run folders made before rollouts kept
``"state"`` stored it as ``"observation"`` that way), so a dataset's state key is its metadata's
``"state_key"``, else ``"state"``, and the judge sees every dataset's state under one name. When
either training dataset has no state vector (Gopher without ``env.game.compact_state``, as in
its ``paper`` profile, records frames only), the judge works on actions alone and the report
says so.

A dataset the judge was trained on is never scored on its training episodes: scoring the human
dataset itself (a real person's recording has no fresh rollouts) gives the held-out human windows'
figure, ``100 * heldout_accuracy_human``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tensordict import TensorDictBase

from hybrid_torchrl.data import ExpertDataset
from hybrid_torchrl.evaluation.judge import JudgeReport, TrajectoryJudge

__all__ = [
    "JUDGE_EPOCHS",
    "JUDGE_WINDOW",
    "MACHINE_LABEL",
    "RunJudge",
    "judge_episodes",
    "judge_unavailable_reason",
    "state_key_of",
]

JUDGE_WINDOW = 16
"""Steps per judged window: 1.6 s of the Apple game at 10 steps per second."""
JUDGE_EPOCHS = 20
MACHINE_LABEL = "dqn"
"""The machine side of the judge's training data: the DQN teacher's ``data/rl_expert``."""
STATE = "state"
"""The name under which the judge sees every dataset's state vector."""


def state_key_of(dataset: ExpertDataset) -> str:
    """The key of ``dataset``'s compact state: its metadata's ``"state_key"``, else ``"state"``."""
    return str(dataset.user_metadata.get("state_key", STATE))


def _has_state(dataset: ExpertDataset) -> bool:
    return state_key_of(dataset) in dataset.td.keys(include_nested=True)


def judge_episodes(dataset: ExpertDataset, *, use_state: bool = True) -> list[TensorDictBase]:
    """One TensorDict per episode holding what the judge reads: ``"action"`` and the state.

    Args:
        dataset: an ExpertDataset folder of whole episodes.
        use_state: also take the state vector (from :func:`state_key_of`), stored as
            ``"state"`` whatever its key in ``dataset``.

    Returns:
        Per-episode TensorDicts with batch ``[T]`` (slices of the memory-mapped data).

    Raises:
        ValueError: ``use_state`` and the dataset has no state under its state key.
    """
    key = state_key_of(dataset)
    keys = dataset.td.keys(include_nested=True)
    if "action" not in keys:
        raise ValueError(f"dataset {dataset.path} has no 'action' key for the judge")
    if use_state and key not in keys:
        raise ValueError(
            f"dataset {dataset.path} has no state vector under {key!r} (its metadata's "
            "'state_key', else 'state'), which the judge was trained on"
        )
    episodes = []
    for start, end in dataset.episodes:
        episode = dataset.td[start:end]
        if not use_state:
            episodes.append(episode.select("action"))
        elif key == STATE:
            episodes.append(episode.select(STATE, "action"))
        else:
            episodes.append(episode.select(key, "action").rename_key_(key, STATE))
    return episodes


def judge_unavailable_reason(
    human_path: str | Path, machine_path: str | Path, *, window: int = JUDGE_WINDOW
) -> str | None:
    """Why no judge can be trained on these datasets, or ``None`` when one can.

    The judge needs at least 2 episodes of ``window`` steps per side: one to train on, one to
    hold out. Short recordings (a person's few games, say) may have fewer.
    """
    for label, path in (("human", human_path), ("machine", machine_path)):
        dataset = ExpertDataset.open(path, verify=False)
        long_enough = sum(length >= window for length in dataset.episode_lengths)
        if long_enough < 2:
            return (
                f"the {label} dataset {path} has {long_enough} episode(s) of at least {window} "
                "steps; the judge needs 2 (one to train on, one to hold out)"
            )
    return None


@dataclass
class RunJudge:
    """A trained judge together with what it was trained on.

    Make one with :meth:`fit`. Attributes:
        judge: the trained :class:`TrajectoryJudge`.
        report: its :class:`JudgeReport` (held-out accuracy, window and episode counts).
        human_label: the human side's name (``"human_proxy"`` or ``"human"``).
        human_path: the human(-proxy) dataset it was trained on.
        machine_path: the machine (DQN teacher) dataset it was trained on.
        uses_state: whether it reads the state vector besides the action.
        human_episodes: episodes in the human dataset.
        machine_episodes: episodes in the machine dataset.
    """

    judge: TrajectoryJudge
    report: JudgeReport
    human_label: str
    human_path: Path
    machine_path: Path
    uses_state: bool
    human_episodes: int
    machine_episodes: int

    @classmethod
    def fit(
        cls,
        human_path: str | Path,
        machine_path: str | Path,
        *,
        n_actions: int,
        human_label: str,
        seed: int = 0,
        window: int = JUDGE_WINDOW,
        epochs: int = JUDGE_EPOCHS,
    ) -> RunJudge:
        """Trains the judge on the human(-proxy) dataset vs the DQN teacher's dataset.

        Training is seeded and runs on one CPU thread, so the same run folder and seed give the
        same judge: the report and the alpha sweep train it separately and agree.

        Args:
            human_path: ``RUN/data/human_proxy`` (or ``RUN/data/human``).
            machine_path: ``RUN/data/rl_expert``.
            n_actions: size of the discrete action space.
            human_label: ``"human_proxy"`` or ``"human"``, for the report's wording.
            seed: seed of the judge's episode split, initialisation and batches.
            window: steps per window.
            epochs: training epochs.

        Raises:
            ValueError: a dataset has fewer than 2 episodes of ``window`` steps (one to train on,
                one to hold out), or the datasets do not fit the judge.
        """
        # Sizes are always checked; the checksums were when the pipeline opened these datasets.
        human = ExpertDataset.open(human_path, verify=False)
        machine = ExpertDataset.open(machine_path, verify=False)
        uses_state = _has_state(human) and _has_state(machine)
        judge = TrajectoryJudge(
            window, feature_keys=(STATE,) if uses_state else (), n_actions=n_actions
        )
        report = judge.fit(
            judge_episodes(human, use_state=uses_state),
            judge_episodes(machine, use_state=uses_state),
            seed=seed,
            epochs=epochs,
        )
        return cls(
            judge=judge,
            report=report,
            human_label=human_label,
            human_path=Path(human_path),
            machine_path=Path(machine_path),
            uses_state=uses_state,
            human_episodes=human.num_episodes,
            machine_episodes=machine.num_episodes,
        )

    def identified_as_human_pct(self, dataset: ExpertDataset) -> float:
        """Percentage of ``dataset``'s windows classified human(-proxy), in ``[0, 100]``.

        The judge's own training datasets are scored on their held-out episodes only.
        """
        path = Path(dataset.path).resolve()
        if path == self.human_path.resolve():
            return 100.0 * self.report.heldout_accuracy_human
        if path == self.machine_path.resolve():
            return 100.0 * (1.0 - self.report.heldout_accuracy_machine)
        return self.judge.identified_as_human_pct(
            judge_episodes(dataset, use_state=self.uses_state)
        )

    def is_informative(self, threshold: float = 0.6) -> bool:
        """Whether the held-out balanced accuracy reaches ``threshold`` (chance is 0.5)."""
        return self.report.is_better_than_chance(threshold)

    def describe(self) -> list[str]:
        """Markdown lines for a report: what the judge read, what it was trained on, how good."""
        report = self.report
        inputs = "state vector + action" if self.uses_state else "actions only (no state vector)"
        human = "human-proxy" if self.human_label == "human_proxy" else "human"
        lines = [
            f"`identified_as_human_pct`: the percentage of an agent's evaluation windows "
            f"({self.judge.window} consecutive steps of {inputs}, from `rollouts/<agent>/`) that a "
            f"trained judge classifies as {human} play.",
            "",
            f"- trained on **`{self.human_label}` vs `{MACHINE_LABEL}` data**: "
            f"`{_relative(self.human_path)}` ({self.human_episodes} episodes) vs "
            f"`{_relative(self.machine_path)}` ({self.machine_episodes} episodes of the DQN "
            "teacher), recorded before and apart from the evaluation rollouts it scores",
            f"- held-out balanced accuracy **{report.heldout_accuracy:.3f}** (human windows "
            f"{report.heldout_accuracy_human:.3f}, machine windows "
            f"{report.heldout_accuracy_machine:.3f}) on {report.n_test_windows[0]} + "
            f"{report.n_test_windows[1]} windows of {report.n_test_episodes[0]} + "
            f"{report.n_test_episodes[1]} held-out episodes; train accuracy "
            f"{report.train_accuracy:.3f} on {report.n_train_windows[0]} + "
            f"{report.n_train_windows[1]} windows of {report.n_train_episodes[0]} + "
            f"{report.n_train_episodes[1]} episodes ({report.epochs} epochs, seed {report.seed})",
        ]
        if not self.is_informative():
            lines.append(
                f"- **the judge is near chance ({report.heldout_accuracy:.3f} < 0.6): its "
                "identified-as-human figures mean nothing here**"
            )
        if self.human_label == "human_proxy":
            lines.append(
                "- the human side is the scripted human proxy, so the figure measures closeness "
                "to that script, not to people"
            )
        else:
            lines.append(
                "- the `human` row is the judge's figure on its held-out human episodes (a "
                "person's recording has no fresh evaluation rollouts)"
            )
        lines.append(
            "- an agent unlike both training sources (one that stands still, say) gets an "
            "arbitrary verdict: read the figure together with the score and the blind test"
        )
        return lines

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready facts: the settings, the training data and the held-out report."""
        return {
            "window": self.judge.window,
            "stride": self.judge.stride,
            "inputs": ["state", "action"] if self.uses_state else ["action"],
            "human_label": self.human_label,
            "machine_label": MACHINE_LABEL,
            "human_path": str(self.human_path),
            "machine_path": str(self.machine_path),
            "human_episodes": self.human_episodes,
            "machine_episodes": self.machine_episodes,
            **self.report.to_dict(),
        }


def _relative(path: Path) -> str:
    # Run folders are moved around: name the datasets by their place in the run folder.
    parts = path.parts
    return "/".join(parts[-2:]) if len(parts) >= 2 else str(path)
