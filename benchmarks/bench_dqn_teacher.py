"""DQN teacher training throughput: ``train_dqn`` on Gopher's compact state vs Stable-Baselines3.

Figures (frames per second: agent steps at frame skip 4, summed over the envs; higher is better):

- ``frames_per_s_with_updates``: the training loop of a short run of the Gopher ``cpu``
  profile's DQN teacher, :func:`hybrid_torchrl.algorithms.dqn.train_dqn` on the 121-number
  compact ``"state"``, with the profile's gradient updates (one every ``dqn.update_every`` frames
  once ``learning_starts`` frames are in): ``train_dqn``'s own ``train/fps``, from its first
  collected step to its last update. Baseline: Stable-Baselines3's ``DQN`` on the same
  observation, env count and update ratio, ``learn``'s loop timed over the same span (by a
  callback, from its training start to its end). The issue's goal is a ratio >= 1.5.
- ``frames_per_s_with_updates_async_collector``: the same training loop with
  ``collector.backend=multiprocess collector.sync=false`` (torchrl's ``MultiAsyncCollector``, one
  worker process): the worker steps the envs for the next batch while the trainer makes the
  updates of the last one, so a batch is collected by the policy of one batch before (weights
  are sent after every batch). SB3's DQN has no such mode; the baseline is the same SB3 run. Wall
  clock only: ``--clock cpu`` would count the trainer process alone, and leaves this row out.
- ``frames_per_s_whole_run``: the same runs timed whole, from building the env to the end
  (ours: the ``train_dqn`` call, final checkpoint included; SB3: the env, the model and
  ``learn``). A real run's hundreds of thousands of frames spread this setup thin.

Each repeat also times the env alone: :class:`GopherStateVecEnv` (the ALE step and the compact
state, no policy, no learner) stepped with random actions for the run's frames, on the chosen
clock. It is the ceiling of any loop that collects and updates in turns in one process, ours or
SB3's, and the notes print it beside the goal's frames/s (``1.5 x`` SB3's), so that a missed
goal shows whether the env itself leaves room for it.

The baseline sees exactly the teacher's observation: :class:`GopherStateVecEnv`, an SB3
``VecEnv`` written here over ale-py's ``AtariVectorEnv``, builds it with the settings of
``make_gopher_env`` and computes :func:`~hybrid_torchrl.envs.atari.frames.gopher_state` of its
frames and last actions, resetting as the torchrl env and its collector do (a lost carrot is
terminal and the game goes on; the reset state has no last action). Its test steps it beside
``make_gopher_env`` and checks the states are identical.

Every setting is read from ``load_config("gopher", "cpu")`` at run time, so the row follows the
profile: env count, update ratio (SB3's ``train_freq`` is one of our collector batches in vector
steps, and ``gradient_steps`` the updates we make on it), batch size, widths, learning rate,
buffer, gamma, n-step, target interval (ours counts updates, SB3 frames: scaled by
``update_every``), exploration schedule, Huber loss, gradient-norm clip, reward clip or scale.
The first figure's loop collects in its own process, the async row with the profile's worker.
Only the budget is short (``--frames``, with ``learning_starts`` small so that most frames carry updates)
and the greedy evaluations and intermediate checkpoints are off. What SB3's DQN cannot do
(Double DQN, a dueling head) it runs without; the notes say so. One torch thread for both.

The two are timed in turns within each repeat (alternating which goes first), after one short
warm-up run of each, and each figure is the median over the repeats. Both make the same number
of gradient updates per run (checked). Prints the config used, each repeat's figures, then one
JSON object per figure.

Run: ``flock /tmp/timing.lock .venv/bin/python benchmarks/bench_dqn_teacher.py [--quick]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shutil
import statistics
import sys
import tempfile
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from common import CLOCKS, emit, figure, note, profile, setup_threads  # noqa: E402

from hybrid_torchrl.algorithms.dqn import DQNConfig, train_dqn
from hybrid_torchrl.algorithms.loop import CHECKPOINT_FILE
from hybrid_torchrl.collectors import CollectorConfig
from hybrid_torchrl.envs.atari.constants import DEFAULT_MAX_EPISODE_STEPS, FRAME_SIZE, GOPHER_ROM
from hybrid_torchrl.envs.atari.frames import STATE_SIZE, gopher_state
from hybrid_torchrl.experiments.config import load_config
from hybrid_torchrl.experiments.tasks.gopher import gopher_task
from hybrid_torchrl.trainers.checkpoint import load_checkpoint

BENCHMARK = "dqn_teacher"
METRIC = "frames_per_s_with_updates"
ASYNC_COLLECTOR = CollectorConfig(backend="multiprocess", num_workers=1, sync=False)
"""The ``_async_collector`` row's collector: one worker process that collects ahead."""
GOAL = 1.5
FULL_BATCHES = 48
"""Collector batches per timed run (``dqn.frames_per_batch`` frames each)."""
QUICK_BATCHES = 12


def _make_vec_env_class():
    # SB3 is imported only when the baseline runs (an optional extra, `bench`).
    from gymnasium import spaces
    from stable_baselines3.common.vec_env import VecEnv

    class GopherStateVecEnv(VecEnv):
        """Gopher's compact state as an SB3 ``VecEnv`` over ale-py's ``AtariVectorEnv``.

        Takes ``make_gopher_env``'s game options (``compact_state`` must be on). Observations are
        ``float32`` ``[num_envs, STATE_SIZE]``, :func:`gopher_state` of the frame stacks and of the
        actions just taken; rewards are the real scores, clipped to ``±reward_clip`` when it is
        > 0, or times ``reward_scale`` (the learner's rewards of ``train_dqn``). A finished game's last state is in ``infos[i]["terminal_observation"]``, and
        ``"TimeLimit.truncated"`` marks a truncation; the returned state is then the reset one
        (no last action). With ``terminal_on_life_loss`` a lost carrot is terminal but the game
        goes on, as ``make_gopher_env`` and torchrl's collector reset it.
        """

        def __init__(
            self,
            num_envs: int,
            *,
            reward_clip: float = 0.0,
            reward_scale: float = 1.0,
            noop_max: int = 30,
            frame_skip: int = 4,
            frame_stack: int = 4,
            terminal_on_life_loss: bool = False,
            sticky_actions: float = 0.0,
            full_action_space: bool = False,
            max_episode_steps: int = DEFAULT_MAX_EPISODE_STEPS,
            num_threads: int = 0,
            thread_affinity_offset: int = -1,
            compact_state: bool = True,
        ) -> None:
            if not compact_state:
                raise ValueError("GopherStateVecEnv serves the compact state: compact_state=True")
            from ale_py.vector_env import AtariVectorEnv

            # The arguments of hybrid_torchrl.envs.atari.vector.AtariVectorEnvWrapper.
            self._vector = AtariVectorEnv(
                GOPHER_ROM,
                num_envs,
                num_threads=num_threads,
                thread_affinity_offset=thread_affinity_offset,
                max_num_frames_per_episode=max_episode_steps * frame_skip,
                repeat_action_probability=sticky_actions,
                full_action_space=full_action_space,
                autoreset_mode="NextStep",
                img_height=FRAME_SIZE,
                img_width=FRAME_SIZE,
                grayscale=True,
                stack_num=frame_stack,
                frameskip=frame_skip,
                maxpool=True,
                noop_max=noop_max,
                episodic_life=False,
                life_loss_info=terminal_on_life_loss,
                reward_clipping=False,
                use_fire_reset=False,
            )
            self._ale = self._vector.ale
            self.reward_clip = reward_clip
            self.reward_scale = reward_scale
            self.terminal_on_life_loss = terminal_on_life_loss
            self.render_mode = None
            self._paddle_strength = np.ones(num_envs, dtype=np.float32)
            self._all = np.arange(num_envs, dtype=np.int64)
            self._actions = np.zeros(num_envs, dtype=np.int64)
            observation_space = spaces.Box(-np.inf, np.inf, (STATE_SIZE,), np.float32)
            action_space = spaces.Discrete(int(self._vector.single_action_space.n))
            super().__init__(num_envs, observation_space, action_space)

        def reset(self) -> np.ndarray:
            seeds = np.array([-1 if s is None else s for s in self._seeds], dtype=np.int64)
            obs, _ = self._ale.reset(self._all, seeds)
            self._reset_seeds()
            return gopher_state(obs).numpy()

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

        def step_wait(self):
            actions = self._actions
            self._ale.send(actions, self._paddle_strength)
            obs, reward, terminated, truncated, info = self._ale.recv()
            state = gopher_state(obs, actions).numpy()
            reward = reward.astype(np.float32)
            if self.reward_clip:
                np.clip(reward, -self.reward_clip, self.reward_clip, out=reward)
            if self.reward_scale != 1:
                reward *= self.reward_scale
            dones = terminated | truncated
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            if dones.any():
                # make_gopher_env's reset of the finished games: a game that only lost a carrot
                # goes on, the others restart.
                restart = dones.copy()
                if self.terminal_on_life_loss:
                    restart &= ~(terminated & (info["lives"] > 0))
                if restart.any():
                    indices = np.flatnonzero(restart).astype(np.int64)
                    obs, _ = self._ale.reset(indices, np.full(len(indices), -1, dtype=np.int64))
                finished = np.flatnonzero(dones)
                for i in finished:
                    infos[i]["terminal_observation"] = state[i].copy()
                    infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                state[finished] = gopher_state(obs[finished]).numpy()
            return state, reward, dones, infos

        def close(self) -> None:
            self._vector = self._ale = None

        def get_attr(self, attr_name: str, indices=None) -> list[Any]:
            return [getattr(self, attr_name)] * len(self._get_indices(indices))

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            setattr(self, attr_name, value)

        def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs):
            method = getattr(self, method_name)
            return [method(*method_args, **method_kwargs)] * len(self._get_indices(indices))

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            return [False] * len(self._get_indices(indices))

    return GopherStateVecEnv


def gopher_state_vec_env(num_envs: int, **options: Any):
    """A :class:`GopherStateVecEnv` (see :func:`_make_vec_env_class`)."""
    return _make_vec_env_class()(num_envs, **options)


@dataclasses.dataclass
class Setup:
    """What both sides train with: the profile's DQN settings on a short budget."""

    dqn: DQNConfig
    game_options: dict[str, Any]
    collector: Any
    seed: int

    @property
    def train_freq(self) -> int:
        """One of our collector batches, in vector steps."""
        return self.dqn.frames_per_batch // self.dqn.num_envs

    @property
    def gradient_steps(self) -> int:
        """The updates ``train_dqn`` makes on one batch."""
        return max(1, self.dqn.frames_per_batch // self.dqn.update_every)

    @property
    def expected_updates(self) -> int:
        """``train_dqn``'s updates: ``gradient_steps`` on every batch that ends at or past
        ``learning_starts``."""
        batches = self.dqn.total_frames // self.dqn.frames_per_batch
        first = max(1, -(-self.dqn.learning_starts // self.dqn.frames_per_batch))
        return max(0, batches - first + 1) * self.gradient_steps

    def with_frames(self, frames: int) -> Setup:
        return dataclasses.replace(self, dqn=_short(self.dqn, frames, self.dqn.learning_starts))


def _short(dqn: DQNConfig, frames: int, learning_starts: int) -> DQNConfig:
    return dataclasses.replace(
        dqn,
        total_frames=frames,
        learning_starts=learning_starts,
        eval_every=0,
        checkpoint_every=frames + 1,
    )


def profile_setup(frames: int, learning_starts: int, seed: int) -> Setup:
    """The Gopher ``cpu`` profile's teacher settings with ``frames`` frames of training.

    Raises:
        ValueError: for ``frames`` that is not a positive multiple of the profile's
            ``dqn.frames_per_batch``, or ``learning_starts`` not below it.
    """
    config = load_config("gopher", "cpu")
    dqn = config.dqn
    if frames < 1 or frames % dqn.frames_per_batch:
        raise ValueError(
            f"--frames ({frames}) must be a positive multiple of the profile's "
            f"dqn.frames_per_batch ({dqn.frames_per_batch})"
        )
    if not 0 <= learning_starts < frames:
        raise ValueError(f"--learning-starts must lie in [0, {frames}), got {learning_starts}")
    if dqn.obs_key != "state":
        raise ValueError(f"the cpu profile's teacher must see 'state', got {dqn.obs_key!r}")
    if (dqn.frames_per_batch // dqn.num_envs) * dqn.num_envs != dqn.frames_per_batch:
        raise ValueError("dqn.frames_per_batch must be a multiple of dqn.num_envs")
    task = gopher_task(config)
    factory = task.make_teacher_env
    if not isinstance(factory, partial):
        raise TypeError(f"expected the teacher env factory to be a functools.partial: {factory!r}")
    options = dict(factory.keywords)
    if not options.get("compact_state"):
        raise ValueError(f"the cpu profile's teacher env has no compact state: {options}")
    # The first figure times the loop in one process whatever the profile collects with; the
    # async row (ASYNC_COLLECTOR, the cpu profile's collector) is the other.
    return Setup(_short(dqn, frames, learning_starts), options, CollectorConfig(), seed)


def _teacher_env(num_envs: int, seed: int, device: str, **options: Any):
    from hybrid_torchrl.envs.atari import make_gopher_env

    return make_gopher_env(num_envs, device=device, seed=seed, **options)


@dataclasses.dataclass
class RunResult:
    """What one timed training run reports."""

    updates: int
    """Gradient updates made."""
    loop_seconds: dict[str, float]
    """Seconds of the training loop alone (from the first collected step to the last update:
    no env or model construction, no final checkpoint), by clock (``wall``, ``cpu``)."""


def _scalar_logger():
    from torchrl.record.loggers import Logger

    class ScalarLogger(Logger):
        """Keeps the last value of each scalar ``train_dqn`` logs (``train/fps`` among them)."""

        def __init__(self) -> None:
            self.scalars: dict[str, float] = {}
            super().__init__(exp_name="bench_dqn_teacher", log_dir="")

        def _create_experiment(self) -> None:
            return None

        def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
            self.scalars[name] = float(value)

        def log_video(self, name, video, step=None, **kwargs) -> None:
            return None

        def log_hparams(self, cfg) -> None:
            return None

        def log_histogram(self, name, data, **kwargs) -> None:
            return None

        def __repr__(self) -> str:
            return "ScalarLogger()"

    return ScalarLogger()


def run_ours(setup: Setup) -> RunResult:
    """One ``train_dqn`` run in a fresh folder (removed after), with a logger as a run has."""
    out_dir = tempfile.mkdtemp(prefix="bench_dqn_teacher_")
    logger = _scalar_logger()
    try:
        train_dqn(
            partial(_teacher_env, **setup.game_options),
            setup.dqn,
            out_dir,
            seed=setup.seed,
            device="cpu",
            logger=logger,
            progress=False,
            collector=setup.collector,
        )
        updates = int(load_checkpoint(os.path.join(out_dir, CHECKPOINT_FILE))["updates"])
    finally:
        shutil.rmtree(out_dir, ignore_errors=True)
    # TrainingLoop's train/fps: frames over the wall time of its collector loop.
    loop = {
        "wall": setup.dqn.total_frames / logger.scalars["train/fps"],
        "cpu": logger.scalars["train/cpu_seconds"],
    }
    return RunResult(updates, loop)


def setup_vec_env(setup: Setup):
    """The baseline's env for ``setup``: the profile's env count, game options and learner
    rewards."""
    dqn = setup.dqn
    return gopher_state_vec_env(
        dqn.num_envs,
        reward_clip=dqn.reward_clip,
        reward_scale=dqn.reward_scale,
        **setup.game_options,
    )


def env_alone(setup: Setup, clock: Callable[[], float]) -> float:
    """Frames per second of :class:`GopherStateVecEnv` alone, random actions, over the run's
    frames (its construction and first reset not timed)."""
    dqn = setup.dqn
    env = setup_vec_env(setup)
    env.seed(setup.seed)
    env.reset()
    rng = np.random.default_rng(setup.seed)
    n_actions = int(env.action_space.n)
    steps = dqn.total_frames // dqn.num_envs
    start = clock()
    for _ in range(steps):
        env.step(rng.integers(0, n_actions, dqn.num_envs))
    seconds = clock() - start
    env.close()
    return steps * dqn.num_envs / seconds


def _loop_timer():
    from stable_baselines3.common.callbacks import BaseCallback

    class LoopTimer(BaseCallback):
        """Times ``learn``'s loop, from after its env reset to its end, on both clocks."""

        def _on_training_start(self) -> None:
            self.started = {name: clock() for name, clock in CLOCKS.items()}

        def _on_step(self) -> bool:
            return True

        def _on_training_end(self) -> None:
            self.seconds = {name: clock() - self.started[name] for name, clock in CLOCKS.items()}

    return LoopTimer()


def sb3_arguments(setup: Setup) -> dict[str, Any]:
    """``stable_baselines3.DQN``'s keyword arguments (besides the env) for ``setup``."""
    dqn = setup.dqn
    return {
        "learning_rate": dqn.lr,
        "buffer_size": dqn.buffer_size,
        # SB3 trains once more than learning_starts frames are in, ours once that many are.
        "learning_starts": max(0, dqn.learning_starts - 1),
        "batch_size": dqn.batch_size,
        "tau": 1.0,
        "gamma": dqn.gamma,
        "train_freq": (setup.train_freq, "step"),
        "gradient_steps": setup.gradient_steps,
        "n_steps": dqn.n_steps,
        # Ours counts gradient updates between target copies, SB3 counts frames.
        "target_update_interval": dqn.target_update_interval * dqn.update_every,
        "exploration_initial_eps": dqn.eps_start,
        "exploration_final_eps": dqn.eps_end,
        "exploration_fraction": dqn.eps_frames / dqn.total_frames,
        "max_grad_norm": dqn.max_grad_norm or float("inf"),
        "policy_kwargs": {
            "net_arch": list(dqn.hidden),
            "activation_fn": torch.nn.ReLU,
            "optimizer_class": torch.optim.Adam,
        },
        "seed": setup.seed,
        "device": "cpu",
        "verbose": 0,
    }


def run_sb3(setup: Setup) -> RunResult:
    """One SB3 ``DQN`` run: the env, the model and ``learn``."""
    from stable_baselines3 import DQN
    from stable_baselines3.common.logger import Logger

    env = setup_vec_env(setup)
    model = DQN("MlpPolicy", env, **sb3_arguments(setup))
    # A logger that writes nothing: without one, learn() makes an SB3-<date> folder under the
    # system's temporary directory at every run and leaves it there.
    model.set_logger(Logger(folder=None, output_formats=[]))
    timer = _loop_timer()
    model.learn(total_timesteps=setup.dqn.total_frames, callback=timer)
    if model.num_timesteps != setup.dqn.total_frames:
        raise RuntimeError(f"SB3 ran {model.num_timesteps} frames, not {setup.dqn.total_frames}")
    env.close()
    return RunResult(int(model._n_updates), timer.seconds)


def differences(dqn: DQNConfig) -> list[str]:
    """What SB3's DQN cannot match of ``dqn``."""
    notes = []
    if dqn.double_dqn:
        notes.append(
            "double_dqn: SB3's DQN has no Double DQN (ours runs one more forward pass of the "
            "online network per update)"
        )
    if dqn.dueling:
        notes.append("dueling: SB3's DQN has no dueling head (its MLP ends in a plain linear)")
    if dqn.loss_function != "smooth_l1":
        notes.append(f"loss_function: SB3's DQN uses the Huber loss, ours {dqn.loss_function}")
    return notes


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a quarter of the frames")
    parser.add_argument(
        "--frames",
        type=int,
        default=None,
        help=f"frames per run (default {FULL_BATCHES} collector batches; quick {QUICK_BATCHES})",
    )
    parser.add_argument(
        "--learning-starts",
        type=int,
        default=None,
        help="random frames before the updates (default: 2 collector batches)",
    )
    parser.add_argument("--repeats", type=int, default=None, help="default: 3")
    parser.add_argument(
        "--warmup-frames",
        type=int,
        default=None,
        help="frames of the untimed warm-up run of each (default: learning starts + 2 batches)",
    )
    parser.add_argument("--clock", choices=sorted(CLOCKS), default="wall")
    parser.add_argument("--torch-threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--profile", action="store_true", help="print cProfile's top functions of one run of each"
    )
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    batch = load_config("gopher", "cpu").dqn.frames_per_batch
    frames = args.frames or batch * (QUICK_BATCHES if args.quick else FULL_BATCHES)
    learning_starts = 2 * batch if args.learning_starts is None else args.learning_starts
    repeats = args.repeats or 3
    if repeats < 1:
        raise ValueError(f"--repeats must be >= 1, got {repeats}")
    setup_threads(args.torch_threads)
    setup = profile_setup(frames, learning_starts, args.seed)
    warmup_frames = args.warmup_frames or min(frames, learning_starts + 2 * batch)
    warmup_frames = -(-warmup_frames // batch) * batch
    dqn = setup.dqn
    import stable_baselines3

    note(f"profile: gopher/cpu, teacher env options: {setup.game_options}")
    note(
        f"dqn: {dqn.num_envs} envs, {dqn.frames_per_batch} frames per batch, 1 update per "
        f"{dqn.update_every} frames ({setup.gradient_steps} per batch), batch_size "
        f"{dqn.batch_size}, hidden {list(dqn.hidden)}, lr {dqn.lr}, buffer {dqn.buffer_size}, "
        f"gamma {dqn.gamma}, n_steps {dqn.n_steps}, double_dqn {dqn.double_dqn}, dueling "
        f"{dqn.dueling}, loss {dqn.loss_function}, target every {dqn.target_update_interval} "
        f"updates, max_grad_norm {dqn.max_grad_norm}, reward_clip {dqn.reward_clip}, reward_scale "
        f"{dqn.reward_scale}, eps "
        f"{dqn.eps_start}->{dqn.eps_end} over {dqn.eps_frames} frames, collector "
        f"{setup.collector.backend}"
    )
    note(
        f"budget: {frames} frames per run, learning_starts {learning_starts} "
        f"({setup.expected_updates} updates per run); greedy evaluations and intermediate "
        f"checkpoints off; warm-up {warmup_frames} frames; {repeats} repeats; clock {args.clock}"
    )
    sb3_args = sb3_arguments(setup)
    note(
        f"stable-baselines3 {stable_baselines3.__version__} DQN: "
        + ", ".join(f"{key}={value}" for key, value in sb3_args.items())
    )
    for text in differences(dqn):
        note(f"differs: {text}")

    runs: dict[str, Callable[[], RunResult]] = {
        "sb3": partial(run_sb3, setup),
        "ours": partial(run_ours, setup),
    }
    async_setup = dataclasses.replace(setup, collector=ASYNC_COLLECTOR)
    if args.clock == "wall":
        runs["ours_async"] = partial(run_ours, async_setup)
    else:
        note("ours_async left out: its CPU time is spread over two processes (wall clock only)")
    warm = setup.with_frames(warmup_frames)
    for run in (run_sb3, run_ours):
        run(warm)
    if "ours_async" in runs:
        run_ours(async_setup.with_frames(warmup_frames))
    if args.profile:
        profile("ours (train_dqn)", runs["ours"], top=25)
        profile("SB3 DQN", runs["sb3"], top=25)
    timer = CLOCKS[args.clock]
    whole: dict[str, list[float]] = {name: [] for name in runs}
    loop: dict[str, list[float]] = {name: [] for name in runs}
    updates: dict[str, list[int]] = {name: [] for name in runs}
    env_only: list[float] = []
    names = list(runs)
    for repeat in range(repeats):
        # Alternate the order so that drifts in the machine's load hit both alike.
        for name in names if repeat % 2 == 0 else names[::-1]:
            start = timer()
            result = runs[name]()
            whole[name].append(frames / (timer() - start))
            loop[name].append(frames / result.loop_seconds[args.clock])
            updates[name].append(result.updates)
        env_only.append(env_alone(setup, timer))
        note(
            f"repeat {repeat + 1}: training loop ours {loop['ours'][-1]:.0f} frames/s, SB3 "
            f"{loop['sb3'][-1]:.0f} (ratio {loop['ours'][-1] / loop['sb3'][-1]:.3f}); whole run "
            f"ours {whole['ours'][-1]:.0f}, SB3 {whole['sb3'][-1]:.0f} (ratio "
            f"{whole['ours'][-1] / whole['sb3'][-1]:.3f})"
            + (
                f"; training loop ours with the async collector {loop['ours_async'][-1]:.0f} "
                f"(ratio {loop['ours_async'][-1] / loop['sb3'][-1]:.3f})"
                if "ours_async" in runs
                else ""
            )
            + f"; the env alone {env_only[-1]:.0f}"
        )
    if {n for name in runs for n in updates[name]} != {setup.expected_updates}:
        raise RuntimeError(
            f"expected {setup.expected_updates} gradient updates per run, got {updates}"
        )
    note(f"load average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    note(f"goal: ratio >= {GOAL} (frames_per_s_with_updates)")
    note(
        f"the goal's frames/s: {GOAL * statistics.median(loop['sb3']):.0f}; the env alone "
        f"(ALE step and compact state, random actions, no policy or updates): "
        f"{statistics.median(env_only):.0f} frames/s, the ceiling of a loop that collects and "
        "updates in turns in one process"
    )
    baseline = (
        f"stable-baselines3 {stable_baselines3.__version__} DQN, same compact state, "
        f"{dqn.num_envs} envs, 1 update per {dqn.update_every} frames"
    )
    emit(
        [
            figure(
                BENCHMARK,
                METRIC,
                statistics.median(loop["ours"]),
                baseline,
                statistics.median(loop["sb3"]),
            ),
            figure(
                BENCHMARK,
                "frames_per_s_whole_run",
                statistics.median(whole["ours"]),
                f"{baseline}, construction included",
                statistics.median(whole["sb3"]),
            ),
        ]
        + (
            [
                figure(
                    BENCHMARK,
                    f"{METRIC}_async_collector",
                    statistics.median(loop["ours_async"]),
                    baseline,
                    statistics.median(loop["sb3"]),
                )
            ]
            if "ours_async" in runs
            else []
        )
    )


if __name__ == "__main__":
    main()
