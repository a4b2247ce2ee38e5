"""The training-loop skeleton: resume after a kill, checkpoints, logging steps, ``train/fps``; and
short runs of DQN, DDPG and GAIL that must print no torchrl warning."""

from __future__ import annotations

import functools
import warnings
from pathlib import Path
from typing import Any

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from hybrid_torchrl.algorithms.loop import TrainingLoop
from hybrid_torchrl.trainers.checkpoint import load_checkpoint

FRAMES_PER_BATCH = 10


class RecordingLogger:
    def __init__(self) -> None:
        self.rows: list[tuple[str, float, int]] = []

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        self.rows.append((name, float(value), int(step)))

    def values(self, name: str) -> list[tuple[int, float]]:
        return [(step, value) for key, value, step in self.rows if key == name]


class ListCollector:
    """A collector stand-in: ``total_frames`` frames in batches of ``FRAMES_PER_BATCH``."""

    def __init__(self, total_frames: int, start: int) -> None:
        self.batches = [
            TensorDict({"frame": torch.arange(f, f + FRAMES_PER_BATCH)}, [FRAMES_PER_BATCH])
            for f in range(start, start + total_frames, FRAMES_PER_BATCH)
        ]
        self.weight_updates = 0
        self.shut_down = False

    def __iter__(self):
        return iter(self.batches)

    def update_policy_weights_(self) -> None:
        self.weight_updates += 1

    def shutdown(self) -> None:
        self.shut_down = True


class FakeClock:
    """Seconds that advance only when a batch is trained on: ``seconds_per_batch`` each."""

    def __init__(self, start: float, seconds_per_batch: float) -> None:
        self.now, self.seconds_per_batch = start, seconds_per_batch

    def __call__(self) -> float:
        return self.now

    def tick(self) -> None:
        self.now += self.seconds_per_batch


class Interrupt(RuntimeError):
    """Raised in the middle of a run, like a kill."""


class CountingLoop(TrainingLoop):
    """A loop whose "network" is a sum of every frame index it has trained on, and which counts
    the batches it trained on (a checkpoint counter)."""

    checkpoint_counters = ("batches",)

    def __init__(
        self,
        out_dir: Path,
        *,
        total_frames: int = 100,
        checkpoint_every: int = 30,
        stop_at_frame: int | None = None,
        clock: FakeClock | None = None,
        logger: RecordingLogger | None = None,
    ) -> None:
        self.fake_clock = clock or FakeClock(1000.0, 0.5)
        super().__init__(
            out_dir,
            total_frames=total_frames,
            checkpoint_every=checkpoint_every,
            description="counting",
            logger=logger,
            progress=False,
            clock=self.fake_clock,
        )
        self.stop_at_frame = stop_at_frame
        self.remaining_asked: list[int] = []
        self.built_at: int | None = None
        self.closed = False

    def build(self) -> None:
        self.built_at = self.frames_done
        self.batches = 0
        self.net = nn.Linear(1, 1, bias=False)
        nn.init.zeros_(self.net.weight)
        self.net.weight.requires_grad_(False)

    def checkpoint_components(self) -> dict[str, nn.Module]:
        return {"net": self.net}

    def make_collector(self, remaining_frames: int) -> ListCollector:
        self.remaining_asked.append(remaining_frames)
        self.collector = ListCollector(remaining_frames, self.frames_done)
        return self.collector

    def train_on(self, batch: TensorDictBase) -> dict[str, float]:
        if self.stop_at_frame is not None and self.frames_done >= self.stop_at_frame:
            raise Interrupt
        assert int(batch["frame"][-1]) + 1 == self.frames_done  # frames_done counts the batch
        self.batches += 1
        with torch.no_grad():
            self.net.weight += batch["frame"].sum()
        self.fake_clock.tick()
        return {"train/sum": float(self.net.weight)}

    def finish(self) -> nn.Module:
        torch.save(self.net.state_dict(), self.out_dir / "net.pt")
        return self.net

    def close(self) -> None:
        self.closed = True


def test_a_whole_run_logs_at_the_frame_count_and_checkpoints_at_the_end(tmp_path: Path):
    logger = RecordingLogger()
    loop = CountingLoop(tmp_path, logger=logger)
    net = loop.run()
    assert float(net.weight) == sum(range(100))
    assert [step for step, _ in logger.values("train/sum")] == list(range(10, 101, 10))
    assert load_checkpoint(tmp_path / "checkpoint.pt")["frames"] == 100
    assert loop.collector.weight_updates == 10 and loop.collector.shut_down
    assert loop.closed and (tmp_path / "net.pt").is_file()


def test_resume_after_a_kill_continues_at_the_checkpoints_frame(tmp_path: Path):
    # Checkpoints every 30 frames land at 30 and 60; the kill comes in the batch ending at 80.
    with pytest.raises(Interrupt):
        CountingLoop(tmp_path, stop_at_frame=80).run()
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert list(state) == ["net", "batches", "frames"]
    assert state["frames"] == 60 and state["batches"] == 6
    assert float(state["net"]["weight"]) == sum(range(60))
    assert not (tmp_path / "net.pt").exists()

    logger = RecordingLogger()
    loop = CountingLoop(tmp_path, logger=logger)
    net = loop.run()
    assert loop.built_at == 60  # frames_done is the checkpoint's before build() seeds with it
    assert loop.remaining_asked == [40]
    assert [step for step, _ in logger.values("train/sum")] == [70, 80, 90, 100]
    # The frames 60-79 trained on before the kill are lost with it and trained on again.
    assert float(net.weight) == sum(range(100))
    assert loop.batches == 10  # the counter resumed at the checkpoint's 6


def test_a_finished_run_builds_and_finishes_without_a_collector(tmp_path: Path):
    CountingLoop(tmp_path).run()
    loop = CountingLoop(tmp_path)
    assert float(loop.run().weight) == sum(range(100))
    assert loop.remaining_asked == []
    # A larger budget extends it by the missing frames only.
    longer = CountingLoop(tmp_path, total_frames=120)
    assert float(longer.run().weight) == sum(range(120))
    assert longer.remaining_asked == [20]


def test_the_last_batch_is_checkpointed_once_by_the_final_checkpoint(tmp_path: Path):
    class Saving(CountingLoop):
        def save(self) -> None:
            saved.append(self.frames_done)
            super().save()

    # Due every 30 frames: at 30 and 60 in the loop; the one due at 90, the last batch, is the
    # final checkpoint itself.
    saved: list[int] = []
    Saving(tmp_path / "a", total_frames=90).run()
    assert saved == [30, 60, 90]
    assert load_checkpoint(tmp_path / "a" / "checkpoint.pt")["frames"] == 90
    # Not due at the last batch (100): the final checkpoint only.
    saved = []
    Saving(tmp_path / "b", total_frames=100).run()
    assert saved == [30, 60, 90, 100]


def test_fps_is_this_process_frames_over_this_process_loop_time(tmp_path: Path):
    with pytest.raises(Interrupt):
        CountingLoop(tmp_path, checkpoint_every=50, stop_at_frame=70).run()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["frames"] == 50

    # The resumed process trains 5 batches of 10 frames at 2 s each: 50 frames in 10 s. Frames
    # since the start of the run (100) or since the last checkpoint would give other numbers.
    logger = RecordingLogger()
    loop = CountingLoop(tmp_path, clock=FakeClock(5000.0, 2.0), logger=logger)
    loop.run()
    assert logger.values("train/fps") == [(100, 5.0)]
    assert loop.fps == pytest.approx(50 / 10)


def test_checkpoint_from_another_run_is_refused_before_building(tmp_path: Path):
    class Refusing(CountingLoop):
        def check_checkpoint(self, state: dict[str, Any]) -> None:
            raise ValueError(f"another run ({state['frames']} frames)")

    CountingLoop(tmp_path, total_frames=30).run()
    before = (tmp_path / "checkpoint.pt").read_bytes()
    loop = Refusing(tmp_path)
    with pytest.raises(ValueError, match="another run"):
        loop.run()
    assert loop.built_at is None
    assert (tmp_path / "checkpoint.pt").read_bytes() == before


# Short runs of the real trainers: torchrl has no note to print about any of them.


def _apple(num_envs: int, seed: int, device: str | torch.device = "cpu"):
    from hybrid_torchrl.envs.apple import make_apple_env

    return make_apple_env(num_envs, obs_type="state", seed=seed, device=device)


def _train_dqn(out_dir: Path) -> None:
    from hybrid_torchrl.algorithms.dqn import DQNConfig, train_dqn

    config = DQNConfig(
        total_frames=200,  # not a multiple of the batch
        frames_per_batch=64,
        num_envs=4,
        learning_starts=100,  # nor is this
        batch_size=16,
        buffer_size=512,
        hidden=[16],
        checkpoint_every=64,
        eval_every=128,
        eval_episodes=1,
    )
    train_dqn(_apple, config, out_dir, progress=False)


def _train_ddpg(out_dir: Path) -> None:
    from hybrid_torchrl.algorithms.ddpg import train_ddpg
    from tests.algorithms.test_ddpg import make_pendulum, small_config

    config = small_config(total_frames=120, warmup_frames=50)
    train_ddpg(make_pendulum, config, out_dir, progress=False)


def _train_gail(out_dir: Path) -> None:
    from hybrid_torchrl.algorithms.gail import train_gail
    from hybrid_torchrl.data import record_episodes
    from tests.algorithms.test_gail import make_pendulum, scripted_expert, small_config

    expert = record_episodes(
        make_pendulum(2, 1),
        scripted_expert,
        out_dir / "expert",
        episodes=2,
        source="rl_expert",
        env_id="Pendulum-v1",
        policy_id="scripted_swing_up",
        frames_per_batch=400,
    )
    train_gail(
        make_pendulum,
        small_config(total_frames=200),
        out_dir / "run",
        rl_expert=expert,
        alpha=1.0,
        progress=False,
    )


@pytest.mark.parametrize("train", [_train_dqn, _train_ddpg, _train_gail])
def test_short_training_prints_no_torchrl_warning(tmp_path: Path, train) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train(tmp_path)
    from_torchrl = [
        f"{w.category.__name__}: {w.message} ({w.filename}:{w.lineno})"
        for w in caught
        if "torchrl" in w.filename or "tensordict" in w.filename
    ]
    assert from_torchrl == []


def test_make_env_is_called_with_num_envs_seed_and_device(tmp_path: Path) -> None:
    from hybrid_torchrl.algorithms.dqn import DQNConfig, train_dqn

    calls: list[tuple] = []

    def make_env(num_envs, seed, device):
        calls.append((num_envs, seed, device))
        return _apple(num_envs, seed, device)

    config = DQNConfig(
        total_frames=64, frames_per_batch=64, num_envs=4, learning_starts=64, hidden=[8]
    )
    train_dqn(
        make_env,
        config,
        tmp_path,
        seed=3,
        progress=False,
        make_eval_env=functools.partial(_apple),
    )
    assert calls == [(4, 3, "cpu")]
