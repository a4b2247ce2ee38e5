"""The one training-loop skeleton that DQN, DDPG and GAIL fill in (SB3's ``learn`` ->
``collect_rollouts`` -> ``train``), so that resume, checkpoints, the progress bar, ``train/fps``
and logging exist once.

torchrl's own :class:`torchrl.trainers.Trainer` takes one loss module and one optimiser and
back-propagates the sum of every ``loss_*`` term at each optimisation step. GAIL trains two
objectives on two schedules (PPO epochs on every batch, the discriminator every ``g_step``
batches) and DDPG steps two optimisers, so neither fits it without working around it. This
skeleton keeps only what the three loops share and leaves each algorithm's update to it.

:meth:`TrainingLoop.run` reads top to bottom::

    checkpoint = load_checkpoint(out_dir / "checkpoint.pt")
    frames_done = checkpoint["frames"] (or 0)
    build()                                    # seed, open_env, networks, losses, optimisers
    load_state_dict(checkpoint)                # checkpoint_components() and counters
    for batch in make_collector(total_frames - frames_done):   # training_collector(...)
        log(train_on(batch) | after_batch())   # at the frame count
        checkpoint when checkpoint_due(), but for the last batch's: the final one is it
    before_final_checkpoint(); checkpoint; log train/fps
    return finish()                            # final weights + config.json
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.collectors import BaseCollector
from torchrl.envs import EnvBase
from torchrl.record.loggers import Logger
from tqdm.auto import tqdm

from hybrid_torchrl.algorithms.common import EnvFactory
from hybrid_torchrl.collectors import CollectorConfig, make_collector
from hybrid_torchrl.trainers.checkpoint import load_checkpoint, save_checkpoint

__all__ = ["CHECKPOINT_FILE", "Stateful", "TrainingLoop"]

CHECKPOINT_FILE = "checkpoint.pt"
_SCORE_KEY = "train/score/mean"


class Stateful(Protocol):
    """What a checkpoint component is: a module, a loss, an optimiser, an exploration module."""

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state_dict: dict[str, Any]) -> Any: ...


@dataclass(frozen=True)
class _EnvRecipe:
    """How :meth:`TrainingLoop.open_env` builds the training env: here, and in each worker of
    the collector (picklable when ``make_env`` and ``wrap`` are)."""

    make_env: EnvFactory
    num_envs: int
    seed: int
    device: str | torch.device
    wrap: Callable[[EnvBase], EnvBase]

    def build(self, num_envs: int) -> EnvBase:
        return self.wrap(self.make_env(num_envs, self.seed, self.device))


class TrainingLoop(ABC):
    """A resumable collector-based training run, written to ``out_dir``.

    A subclass builds its env (:meth:`open_env`), networks and optimisers in :meth:`build`, names
    what a checkpoint holds once (:meth:`checkpoint_components` and
    :attr:`checkpoint_counters`), builds its collector (:meth:`make_collector`, usually through
    :meth:`training_collector`), trains on each batch (:meth:`train_on`) and writes its final
    weights (:meth:`finish`). :meth:`run` does the rest:

    * **resume**: ``out_dir/checkpoint.pt``, when there is one, sets :attr:`frames_done` before
      :meth:`build` (so a subclass can seed with it) and is loaded after it; only the frames
      still missing are collected, so a larger ``total_frames`` extends a finished run.
    * **checkpoints**: written atomically whenever :meth:`checkpoint_due` says (default every
      ``checkpoint_every`` frames) and at the end; each holds ``"frames"`` besides
      :meth:`state_dict`: the state dict of every :meth:`checkpoint_components` entry and the
      value of every :attr:`checkpoint_counters` attribute, under their own names.
    * **logging**: the values :meth:`train_on` and :meth:`after_batch` return are logged at the
      frame count (``step=frames_done``), and at the end ``train/fps``, frames collected in this
      process over the wall time of this process's loop (:attr:`fps`), and
      ``train/cpu_seconds``, this process's CPU time over that loop (:attr:`cpu_seconds`).
    * **progress**: a tqdm bar over ``total_frames``, starting at the resumed frame.

    Args:
        out_dir: the run folder (created if missing).
        total_frames: frames of the whole run, over every resume.
        checkpoint_every: frames between checkpoints, for the default :meth:`checkpoint_due`.
        description: the progress bar's label.
        logger: a torchrl logger, or ``None``.
        progress: show the progress bar.
        clock: seconds of a monotonic clock, for ``train/fps``.
        collector: the backend of :meth:`training_collector`; ``None`` is a single process.
    """

    checkpoint_counters: tuple[str, ...] = ()
    """Names of the int attributes a checkpoint holds besides ``"frames"`` (gradient updates,
    batches), each under its own name."""

    def __init__(
        self,
        out_dir: str | Path,
        *,
        total_frames: int,
        checkpoint_every: int | None = None,
        description: str = "training",
        logger: Logger | None = None,
        progress: bool = True,
        clock: Callable[[], float] = time.monotonic,
        collector: CollectorConfig | None = None,
    ) -> None:
        self.out_dir = Path(out_dir)
        self.total_frames = total_frames
        self.checkpoint_every = checkpoint_every
        self.description = description
        self.logger = logger
        self.progress = progress
        self.clock = clock
        self.backend = collector
        self.frames_done = 0
        """Frames collected so far, over every resume."""
        self.fps: float | None = None
        """``train/fps`` of this process's loop, once it has run."""
        self.cpu_seconds: float | None = None
        """``train/cpu_seconds``: CPU seconds of this process (all its threads) over the same loop
        as :attr:`fps`, once it has run; steadier than wall time on a shared machine."""
        self.env: EnvBase | None = None
        """The training env, once :meth:`open_env` built it."""
        self._env_recipe: _EnvRecipe | None = None

    @property
    def checkpoint_file(self) -> Path:
        """``out_dir/checkpoint.pt``."""
        return self.out_dir / CHECKPOINT_FILE

    # What an algorithm fills in.

    def check_checkpoint(self, state: dict[str, Any]) -> None:
        """Refuses a checkpoint that belongs to another run, before anything is built.

        Raises:
            ValueError: naming what differs (the default accepts every checkpoint).
        """
        return None

    @abstractmethod
    def build(self) -> None:
        """Seeds and builds the env, networks, losses and optimisers; :attr:`frames_done` is
        already the checkpoint's."""

    @abstractmethod
    def checkpoint_components(self) -> dict[str, Stateful]:
        """What :meth:`build` made that a checkpoint holds, by name: losses (networks and their
        targets), optimisers, exploration modules; saved with ``state_dict()`` and restored with
        ``load_state_dict()``."""

    @abstractmethod
    def make_collector(self, remaining_frames: int) -> BaseCollector:
        """The collector of the ``remaining_frames`` frames still to collect."""

    @abstractmethod
    def train_on(self, batch: TensorDictBase) -> dict[str, float]:
        """Trains on one collected batch (:attr:`frames_done` already counts it) and returns
        the values to log at that frame count."""

    def after_batch(self) -> dict[str, float]:
        """Runs after each batch's training and weight update (DQN's greedy evaluations);
        returns values to log."""
        return {}

    def checkpoint_due(self, last_checkpoint: int) -> bool:
        """Whether to write a checkpoint after this batch; ``last_checkpoint`` is the frame of
        the last one (or of the start of this process)."""
        if self.checkpoint_every is None:
            return False
        return self.frames_done - last_checkpoint >= self.checkpoint_every

    def before_final_checkpoint(self) -> dict[str, float]:
        """Runs once the last batch is trained on, before the final checkpoint; returns values
        to log."""
        return {}

    def postfix(self, values: dict[str, float]) -> dict[str, str]:
        """The progress bar's postfix after a batch (default: the mean score, when a batch
        ended an episode)."""
        if _SCORE_KEY in values:
            return {"score": f"{values[_SCORE_KEY]:.1f}"}
        return {}

    @abstractmethod
    def finish(self) -> nn.Module:
        """Writes the final weights and ``config.json``; returns the trained module. Runs also
        when the checkpoint already held the whole run."""

    def close(self) -> None:
        """Releases what :meth:`build` opened (default: the env of :meth:`open_env`); runs even
        when training fails."""
        if self.env is not None:
            self.env.close()

    # What an algorithm calls.

    def open_env(
        self,
        make_env: EnvFactory,
        *,
        num_envs: int,
        seed: int,
        device: str | torch.device,
        wrap: Callable[[EnvBase], EnvBase],
    ) -> EnvBase:
        """Builds :attr:`env`, ``wrap(make_env(num_envs, seed, device))``, in this process, and
        keeps the recipe for the workers of :meth:`training_collector`.

        Args:
            make_env: the trainer's env factory (picklable for the ``multiprocess`` and ``ray``
                backends).
            num_envs: env copies in all (shared out between the collector's workers).
            seed: the envs' seed (every worker's copies are seeded with it, as ``make_env``
                seeds them).
            device: device of the env tensors.
            wrap: the training transforms the trainer adds (picklable, for the workers).
        """
        self._env_recipe = _EnvRecipe(make_env, num_envs, seed, device, wrap)
        self.env = self._env_recipe.build(num_envs)
        return self.env

    def training_collector(
        self,
        policy: nn.Module,
        remaining_frames: int,
        *,
        frames_per_batch: int,
        init_random_frames: int = 0,
        track_traj_ids: bool = True,
    ) -> BaseCollector:
        """The collector of ``policy`` on the ``collector`` backend
        (:func:`hybrid_torchrl.collectors.make_collector`).

        ``"single"`` steps :attr:`env`, the env of :meth:`open_env`, in this process.
        ``"multiprocess"`` and ``"ray"`` build :meth:`open_env`'s env again in every worker, each
        with its share of the ``num_envs`` copies.

        Args:
            policy: the exploring policy, a module of the trainer's on the env's device.
            remaining_frames: frames to collect.
            frames_per_batch: frames per yielded batch, summed over envs (and workers).
            init_random_frames: frames acted at random before the policy acts.
            track_traj_ids: whether the batches carry ``("collector", "traj_ids")``. ``False``
                spares the single-process collector that bookkeeping at every step, for a
                trainer that reads episode ends from ``done`` alone; torchrl's multi-process and
                Ray collectors always write the ids.

        Raises:
            ValueError: ``num_envs`` is not a multiple of the backend's workers.
        """
        recipe = self._env_recipe
        if recipe is None:
            raise RuntimeError("training_collector needs the env of open_env(), in build()")
        backend = self.backend or CollectorConfig()
        if backend.backend == "single":
            source: EnvBase | Callable[[], EnvBase] = self.env
        else:
            if recipe.num_envs % backend.num_workers:
                raise ValueError(
                    f"num_envs ({recipe.num_envs}) must be a multiple of collector.num_workers "
                    f"({backend.num_workers}): each worker steps an equal share of the envs"
                )
            source = partial(recipe.build, recipe.num_envs // backend.num_workers)
        extra: dict[str, Any] = {}
        if backend.backend == "single" and not track_traj_ids:
            extra["track_traj_ids"] = False
        return make_collector(
            source,
            policy,
            backend=backend.backend,
            num_workers=backend.num_workers,
            sync=backend.sync,
            frames_per_batch=frames_per_batch,
            total_frames=remaining_frames,
            device=recipe.device,
            init_random_frames=init_random_frames,
            # A module of ours, on its device: torchrl need not wrap or check it. (make_collector
            # already leaves the env's transforms as they are: the trainer added what the policy
            # reads.)
            trust_policy=True,
            **extra,
        )

    # The skeleton.

    def state_dict(self) -> dict[str, Any]:
        """What a checkpoint holds besides ``"frames"``: the components' state dicts, then the
        counters."""
        state: dict[str, Any] = {
            name: component.state_dict() for name, component in self.checkpoint_components().items()
        }
        for name in self.checkpoint_counters:
            state[name] = getattr(self, name)
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restores a checkpoint written from :meth:`state_dict` (``"frames"`` included)."""
        for name, component in self.checkpoint_components().items():
            component.load_state_dict(state[name])
        for name in self.checkpoint_counters:
            setattr(self, name, int(state[name]))

    def run(self) -> nn.Module:
        """Loads the checkpoint, builds, trains on the missing frames, checkpoints, finishes."""
        self.out_dir.mkdir(parents=True, exist_ok=True)
        state = load_checkpoint(self.checkpoint_file)
        if state is not None:
            self.check_checkpoint(state)
            self.frames_done = int(state["frames"])
        try:
            self.build()
            if state is not None:
                self.load_state_dict(state)
            remaining = self.total_frames - self.frames_done
            if remaining > 0:
                self._train(remaining)
            return self.finish()
        finally:
            self.close()

    def log(self, values: dict[str, float]) -> None:
        """Logs ``values`` at the current frame count."""
        if self.logger is None:
            return
        for name, value in values.items():
            self.logger.log_scalar(name, value, step=self.frames_done)

    def save(self) -> None:
        """Writes the checkpoint (atomically: a kill while saving keeps the previous one)."""
        save_checkpoint(self.checkpoint_file, {**self.state_dict(), "frames": self.frames_done})

    def _train(self, remaining: int) -> None:
        collector = self.make_collector(remaining)
        bar = tqdm(
            total=self.total_frames,
            initial=self.frames_done,
            desc=self.description,
            unit="frame",
            disable=not self.progress,
        )
        start_frames = last_checkpoint = self.frames_done
        started, cpu_started = self.clock(), time.process_time()
        try:
            for batch in collector:
                frames = batch.numel()
                self.frames_done += frames
                values = self.train_on(batch)
                collector.update_policy_weights_()
                values.update(self.after_batch())
                self.log(values)
                bar.update(frames)
                postfix = self.postfix(values)
                if postfix:
                    bar.set_postfix(postfix)
                # The last batch's checkpoint is the final one, written once the loop ends;
                # writing it here as well would only save the same state twice.
                if self.frames_done < self.total_frames and self.checkpoint_due(last_checkpoint):
                    self.save()
                    last_checkpoint = self.frames_done
            elapsed = self.clock() - started
            cpu = time.process_time() - cpu_started
        finally:
            collector.shutdown()
            bar.close()
        self.log(self.before_final_checkpoint())
        self.save()
        self.fps = (self.frames_done - start_frames) / max(elapsed, 1e-9)
        self.cpu_seconds = cpu
        self.log({"train/fps": self.fps, "train/cpu_seconds": self.cpu_seconds})
