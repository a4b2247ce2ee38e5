"""Recording torchrl rollouts: cutting collector batches into finished episodes and writing them."""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs import EnvBase, ExplorationType

from hybrid_torchrl.data.dataset import ExpertDataset
from hybrid_torchrl.data.meta import key_name, key_tuple
from hybrid_torchrl.data.writer import DONE_KEY, DatasetWriter

TRAJ_KEY = ("collector", "traj_ids")
"""Where torchrl collectors write each step's trajectory id."""

NestedKey = str | tuple[str, ...]


def split_episodes(
    batch: TensorDictBase,
    *,
    done_key: NestedKey = DONE_KEY,
    traj_key: NestedKey | None = TRAJ_KEY,
) -> tuple[list[TensorDictBase], list[TensorDictBase]]:
    """Cuts a rollout or collector batch into finished episodes and per-env unfinished tails.

    An episode ends at a step whose ``done_key`` is true. If the batch holds ``traj_key`` (torchrl
    collectors write ``("collector", "traj_ids")``), a change of trajectory id without ``done``
    (e.g. ``reset_at_each_iter=True``) ends a piece that never finished: it is dropped.

    Args:
        batch: batch size ``[T]`` (one env) or ``[N, T]`` (N envs, time last, as collectors and
            ``env.rollout`` of a batched env give it).
        done_key: the done flag of each transition.
        traj_key: trajectory ids, if any; ``None`` ignores them.

    Returns:
        ``(episodes, tails)``: finished episodes (batch ``[T_i]``, views of ``batch``) ordered by
        the step they finished at, then by env; and for each env the steps after its last finished
        episode (batch ``[t]``, possibly ``t = 0``).

    Raises:
        ValueError: if ``batch`` is not ``[T]`` or ``[N, T]`` or lacks ``done_key``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> done = torch.tensor([False, True, False, False, True, False]).unsqueeze(-1)
        >>> batch = TensorDict({"step": torch.arange(6), "next": {"done": done}}, [6])
        >>> episodes, tails = split_episodes(batch)
        >>> [episode["step"].tolist() for episode in episodes], tails[0]["step"].tolist()
        ([[0, 1], [2, 3, 4]], [5])
    """
    rows = _env_rows(batch, done_key)
    finished: list[tuple[int, int, TensorDictBase]] = []
    tails: list[TensorDictBase] = []
    for env_index, row in enumerate(rows):
        segments, tail_start = _cut(row, done_key, traj_key)
        for start, end in segments:
            finished.append((end, env_index, row[start:end]))
        tails.append(row[tail_start:])
    finished.sort(key=lambda item: item[:2])
    return [episode for _, _, episode in finished], tails


def _env_rows(batch: TensorDictBase, done_key: NestedKey) -> list[TensorDictBase]:
    if not isinstance(batch, TensorDictBase):
        raise ValueError(f"expected a TensorDict batch, got {type(batch).__name__}")
    if batch.batch_dims == 1:
        rows = [batch]
    elif batch.batch_dims == 2:
        rows = list(batch.unbind(0))
    else:
        raise ValueError(
            f"expected a batch of size [T] or [N, T], got {list(batch.batch_size)}: flatten the "
            "env dimensions first"
        )
    if batch.get(done_key, None) is None:
        raise ValueError(f"the batch has no done key {key_name(key_tuple(done_key))}")
    return rows


def _cut(
    row: TensorDictBase, done_key: NestedKey, traj_key: NestedKey | None
) -> tuple[list[tuple[int, int]], int]:
    """Returns the finished ``(start, end)`` segments of a ``[T]`` row and where its tail starts."""
    length = row.batch_size[0]
    done = row.get(done_key).reshape(length, -1).any(-1)
    broken = torch.zeros(length, dtype=torch.bool)
    traj = row.get(traj_key, None) if traj_key is not None else None
    if traj is not None and length > 1:
        traj = traj.reshape(length, -1)[:, 0]
        # A new trajectory id after a step that is not done: the old trajectory was abandoned.
        broken[:-1] = (traj[1:] != traj[:-1]) & ~done[:-1]
    segments = []
    start = 0
    for step in torch.nonzero(done | broken).flatten().tolist():
        if done[step]:
            segments.append((start, step + 1))
        start = step + 1
    return segments, start


class EpisodeRecorder:
    """Writes every episode that finishes in a stream of collector batches to a dataset.

    Steps of an episode still running at the end of a batch are kept per env and joined with the
    next batch of that env; only finished episodes are written. Pass the collector's batches, or
    ``env.rollout(...)`` outputs, to :meth:`extend`; the unfinished rest is dropped when recording
    stops (an interrupted episode is not an episode).

    Args:
        writer: an open :class:`DatasetWriter`; the recorder does not close it.

    Keyword Args:
        done_key: the done flag of each transition.
        exclude_keys: keys not stored (default: the collector's bookkeeping, ``"collector"``).
        rename_keys: store ``{old: new}`` under the new key, e.g.
            ``{"action_value": "teacher_action_value"}`` for a DQN teacher's Q-values.
        max_episodes: stop writing after this many episodes (later ones are dropped).

    Examples:
        Two Apple games played by the human proxy, 200 steps of each per batch: each game ends
        a 150-step episode in the first batch and one more in the second (its first 50 steps
        were kept from the first batch); the third episode fills the recorder, and the 100
        steps of each game after its second episode are left pending.

        >>> import tempfile
        >>> from hybrid_torchrl.collectors import make_collector
        >>> from hybrid_torchrl.envs.apple import ENV_ID, AppleGameEnv, AppleHumanProxy
        >>> collector = make_collector(lambda: AppleGameEnv((2,), obs_type="state", seed=0),
        ...                            AppleHumanProxy(seed=0), frames_per_batch=400)
        >>> folder = tempfile.TemporaryDirectory()
        >>> with ExpertDataset.writer(folder.name, source="human_proxy", env_id=ENV_ID) as writer:
        ...     recorder = EpisodeRecorder(writer, max_episodes=3)
        ...     for batch in collector:
        ...         written = recorder.extend(batch)
        ...         if recorder.full:
        ...             break
        >>> collector.shutdown()
        >>> recorder.episodes_written, recorder.pending_transitions
        (3, 200)
        >>> ExpertDataset.open(folder.name).episode_lengths
        [150, 150, 150]
        >>> folder.cleanup()
    """

    def __init__(
        self,
        writer: DatasetWriter,
        *,
        done_key: NestedKey = DONE_KEY,
        exclude_keys: Sequence[NestedKey] = ("collector",),
        rename_keys: Mapping[NestedKey, NestedKey] | None = None,
        max_episodes: int | None = None,
    ) -> None:
        if not isinstance(writer, DatasetWriter):
            raise ValueError(f"writer must be a DatasetWriter, got {type(writer).__name__}")
        if max_episodes is not None and (
            isinstance(max_episodes, bool) or not isinstance(max_episodes, int) or max_episodes < 1
        ):
            raise ValueError(f"max_episodes must be a positive int or None, got {max_episodes!r}")
        self.writer = writer
        self.done_key = key_tuple(done_key)
        self.exclude_keys = [key_tuple(key) for key in exclude_keys]
        self.rename_keys = {key_tuple(k): key_tuple(v) for k, v in (rename_keys or {}).items()}
        self.max_episodes = max_episodes
        self.episodes_written = 0
        self.transitions_written = 0
        self.dropped_transitions = 0
        self._pending: list[TensorDictBase] | None = None

    @property
    def full(self) -> bool:
        """Whether ``max_episodes`` episodes were written."""
        return self.max_episodes is not None and self.episodes_written >= self.max_episodes

    @property
    def pending_transitions(self) -> int:
        """Steps of unfinished episodes kept for the next batch, over all envs."""
        return sum(piece.batch_size[0] for piece in self._pending or [])

    def extend(self, batch: TensorDictBase) -> int:
        """Writes the episodes that finish in ``batch`` (joined with the steps kept from before).

        Args:
            batch: batch size ``[T]`` or ``[N, T]``; N must stay the same between calls.

        Returns:
            The number of episodes written by this call.

        Raises:
            ValueError: for a bad batch shape, a change of N, or an episode the writer rejects.
        """
        rows = _env_rows(batch, self.done_key)
        if self._pending is None:
            self._pending = [row[:0] for row in rows]
        if len(rows) != len(self._pending):
            raise ValueError(
                f"the batch holds {len(rows)} envs, earlier batches held {len(self._pending)}"
            )
        finished: list[tuple[int, int, TensorDictBase]] = []
        for env_index, row in enumerate(rows):
            pending = self._pending[env_index]
            if pending.batch_size[0] and not self._continues(pending, row):
                self.dropped_transitions += pending.batch_size[0]
                pending = row[:0]
            offset = pending.batch_size[0]
            joined = torch.cat([pending, row], 0) if offset else row
            segments, tail_start = _cut(joined, self.done_key, TRAJ_KEY)
            for start, end in segments:
                finished.append((end - offset, env_index, joined[start:end]))
            dropped = tail_start - (segments[-1][1] if segments else 0)
            self.dropped_transitions += dropped
            # Collectors reuse their output buffers: keep a copy of the unfinished tail.
            self._pending[env_index] = joined[tail_start:].clone()
        finished.sort(key=lambda item: item[:2])
        written = 0
        for _, _, episode in finished:
            if self.full:
                break
            self.writer.add_episode(self._prepare(episode))
            self.episodes_written += 1
            self.transitions_written += episode.batch_size[0]
            written += 1
        return written

    def discard_pending(self) -> int:
        """Drops the kept steps of unfinished episodes; returns how many steps were dropped."""
        count = self.pending_transitions
        self.dropped_transitions += count
        self._pending = None
        return count

    def _continues(self, pending: TensorDictBase, row: TensorDictBase) -> bool:
        # Without trajectory ids, batches of an env are taken to follow each other.
        before, after = pending.get(TRAJ_KEY, None), row.get(TRAJ_KEY, None)
        if before is None or after is None:
            return True
        return bool((before[-1] == after[0]).all())

    def _prepare(self, episode: TensorDictBase) -> TensorDictBase:
        episode = episode.exclude(*self.exclude_keys)
        for old, new in self.rename_keys.items():
            if episode.get(old, None) is None:
                raise ValueError(
                    f"rename_keys names {key_name(old)}, which the episode does not hold"
                )
            episode.rename_key_(old, new)
        return episode


def record_episodes(
    env: EnvBase | Callable[[], EnvBase],
    policy: Callable[[TensorDictBase], TensorDictBase] | None,
    path: str | os.PathLike[str],
    *,
    episodes: int,
    source: str,
    env_id: str,
    policy_id: str | None = None,
    metadata: Mapping[str, Any] | None = None,
    frames_per_batch: int = 256,
    max_frames: int | None = None,
    max_frames_per_traj: int | None = None,
    exploration_type: ExplorationType | None = None,
    rename_keys: Mapping[NestedKey, NestedKey] | None = None,
) -> ExpertDataset:
    """Runs ``policy`` in ``env`` with a torchrl :class:`~torchrl.collectors.Collector` and
    records ``episodes`` finished episodes into the dataset at ``path`` (appending if it exists).

    Args:
        env: the environment, or a function that makes it; the collector closes it at the end.
        policy: the acting policy; ``None`` acts at random from the action spec.
        path: the dataset folder.

    Keyword Args:
        episodes: finished episodes to record.
        source: ``"rl_expert"`` for a trained agent, ``"human_proxy"`` for a scripted stand-in.
        env_id: the environment's id, stored in the dataset.
        policy_id: who or what acted, stored in the dataset.
        metadata: extra JSON facts stored in the dataset.
        frames_per_batch: steps per collector batch (over all envs of a batched env).
        max_frames: stop after this many steps even if fewer episodes finished (a warning says
            so); ``None`` waits for ``episodes``.
        max_frames_per_traj: truncate episodes at this length (the collector marks them done).
        exploration_type: the collector's exploration type (its default is random sampling).
        rename_keys: see :class:`EpisodeRecorder`.

    Returns:
        The dataset, opened read-only after recording.

    Raises:
        ValueError: for bad arguments (see :class:`DatasetWriter`).
    """
    for name, value in (("episodes", episodes), ("frames_per_batch", frames_per_batch)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    if max_frames is not None and (
        isinstance(max_frames, bool) or not isinstance(max_frames, int) or max_frames < 1
    ):
        raise ValueError(f"max_frames must be a positive int or None, got {max_frames!r}")
    collector_kwargs: dict[str, Any] = {}
    if exploration_type is not None:
        collector_kwargs["exploration_type"] = exploration_type
    with DatasetWriter(
        path, source=source, env_id=env_id, policy_id=policy_id, metadata=metadata
    ) as writer:
        recorder = EpisodeRecorder(writer, rename_keys=rename_keys, max_episodes=episodes)
        collector = Collector(
            env,
            policy,
            frames_per_batch=frames_per_batch,
            total_frames=-1 if max_frames is None else max_frames,
            max_frames_per_traj=max_frames_per_traj,
            # The env as given, as make_collector does (torchrl 0.15 warns when it is unset).
            auto_register_policy_transforms=False,
            **collector_kwargs,
        )
        try:
            for batch in collector:
                recorder.extend(batch)
                if recorder.full:
                    break
        finally:
            collector.shutdown()
    if not recorder.full:
        warnings.warn(
            f"recorded {recorder.episodes_written} of {episodes} episodes within "
            f"max_frames={max_frames}",
            stacklevel=2,
        )
    return ExpertDataset.open(path, verify=False)
