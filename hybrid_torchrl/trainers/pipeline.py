"""The discrete-action reproduction chain, shared by the Apple game and Gopher.

One run folder holds every stage's output. Stages run in order and each one is marked done in
``stages.json`` only once its outputs are on disk, so re-running the same command skips finished
stages, and a killed run resumes inside the stage it was in (datasets keep their finished
episodes, trainers resume from their checkpoints)::

    RUN/
      config.yaml  stages.json  report.md  results.csv  *.png
      data/human_proxy/ (or data/human/)   data/rl_expert/     ExpertDataset folders
      teacher/    students/il/    students/hybrid/               checkpoints, weights, curves
      rollouts/<agent>/                                          evaluation episodes
      logs/                                                      CSV / TensorBoard / W&B
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from tqdm.auto import tqdm

from hybrid_torchrl.data import ROLLOUT_KEYS, EpisodeRecorder, ExpertDataset
from hybrid_torchrl.data.meta import write_json_atomic
from hybrid_torchrl.trainers.config import DiscreteRunConfig, to_dict
from hybrid_torchrl.trainers.dqn import greedy, load_teacher, train_dqn
from hybrid_torchrl.trainers.logging import make_logger
from hybrid_torchrl.trainers.student import load_student, train_student

STAGES = ("human", "teacher", "rl_expert", "il", "hybrid", "evaluate", "report")


@dataclass
class DiscreteTask:
    """What the shared chain needs to know about one discrete-action environment.

    Attributes:
        name: short name (``"apple"``, ``"gopher"``).
        env_id: the id stored in datasets.
        make_env: ``make_env(num_envs, seed, device) -> EnvBase``, a batched env whose
            ``"observation"`` the students see (and whatever the teacher's ``obs_key`` names).
        make_human_proxy: ``make_human_proxy(seed) -> policy`` writing ``"action"``.
        n_actions: size of the discrete action space.
        eval_exclude_keys: keys not kept in evaluation rollouts (large frames, say).
        eval_metadata: facts stored with evaluation rollouts, e.g. ``{"fps": 10}`` for clips.
    """

    name: str
    env_id: str
    make_env: Callable[[int, int, str], EnvBase]
    make_human_proxy: Callable[[int], Callable[[TensorDictBase], TensorDictBase]]
    n_actions: int
    eval_exclude_keys: tuple = ("collector",)
    eval_metadata: dict | None = None


def resolve_device(device: str) -> str:
    """``"auto"`` is CUDA when there is one, else CPU; asking for CUDA without one is an error."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("device=cuda was asked for but torch sees no CUDA device")
    return device


class RunFolder:
    """A run folder and its ``stages.json`` ledger of finished stages."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.mkdir(parents=True, exist_ok=True)
        self.ledger = self.path / "stages.json"

    def finished(self) -> dict[str, Any]:
        if not self.ledger.exists():
            return {}
        return json.loads(self.ledger.read_text())

    def mark(self, stage: str, **facts: Any) -> None:
        done = self.finished()
        done[stage] = {"finished_at": time.strftime("%Y-%m-%dT%H:%M:%S"), **facts}
        write_json_atomic(self.ledger, done)


def check_run_config(run: RunFolder, config: DiscreteRunConfig) -> None:
    """Writes ``config.yaml`` on the first run; later runs must use the same config."""
    file = run.path / "config.yaml"
    text = OmegaConf.to_yaml(OmegaConf.create(to_dict(config)))
    if not file.exists():
        file.write_text(text)
    elif file.read_text() != text:
        raise ValueError(
            f"{run.path} was started with another config ({file}); use a new --run-dir, or the "
            "same profile and overrides to resume it"
        )


def run_discrete(
    task: DiscreteTask,
    config: DiscreteRunConfig,
    run_dir: str | Path,
    *,
    human_dataset: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Runs (or resumes) the whole chain and returns the run folder."""
    from hybrid_torchrl.evaluation.report import write_report

    run = RunFolder(run_dir)
    check_run_config(run, config)
    device = resolve_device(config.device)
    if config.threads:
        torch.set_num_threads(config.threads)
    if config.needs_gpu and device != "cuda":
        print(
            f"[{task.name}] warning: the {config.profile} profile is sized for a GPU; on "
            f"{device} it will take very long (see configs/{task.name}/{config.profile}.yaml)"
        )
    logger = make_logger(
        config.logger.backend, exp_name=task.name, log_dir=run.path / "logs", config=to_dict(config)
    )
    seed = config.seed
    human_label = "human" if human_dataset is not None else "human_proxy"
    timings: dict[str, float] = {}

    def stage(name: str, work: Callable[[], dict | None]) -> None:
        if name in run.finished():
            print(f"[{task.name}] {name}: already finished, skipped")
            return
        print(f"[{task.name}] {name} ...", flush=True)
        started = time.monotonic()
        facts = work()
        facts = facts if isinstance(facts, dict) else {}
        timings[name] = time.monotonic() - started
        run.mark(name, seconds=round(timings[name], 2), **facts)

    human_path = run.path / "data" / human_label
    rl_path = run.path / "data" / "rl_expert"
    teacher_dir = run.path / "teacher"

    # 1. human(-proxy) demonstrations
    def record_human() -> dict:
        if human_dataset is not None:
            source = ExpertDataset.open(human_dataset)
            if source.source != "human":
                raise ValueError(
                    f"--human {human_dataset} holds source {source.source!r}, expected 'human'"
                )
            if human_path.exists():
                shutil.rmtree(human_path)
            shutil.copytree(source.path, human_path)
            return {"source": "human", "copied_from": str(human_dataset)}
        record(
            task,
            task.make_human_proxy(seed),
            human_path,
            frames=config.data.human_frames,
            source="human_proxy",
            policy_id=f"{task.name}-human-proxy",
            seed=seed + 1,
            num_envs=config.data.record_envs,
            device="cpu",
            progress=progress,
        )
        return {"source": "human_proxy"}

    stage("human", record_human)

    # 2. the DQN teacher
    def make_env(num_envs: int, env_seed: int) -> EnvBase:
        return task.make_env(num_envs, env_seed, device)

    stage(
        "teacher",
        lambda: train_dqn(
            make_env,
            config.dqn,
            teacher_dir,
            seed=seed,
            device=device,
            logger=logger,
            progress=progress,
        ),
    )
    probe_env = make_env(1, seed)
    teacher = load_teacher(probe_env, config.dqn, teacher_dir, device=device)

    # 3. RL-expert demonstrations, with the teacher's Q-values stored for distillation
    stage(
        "rl_expert",
        lambda: record(
            task,
            greedy(teacher),
            rl_path,
            frames=config.data.rl_expert_frames,
            source="rl_expert",
            policy_id=f"{task.name}-dqn",
            seed=seed + 2,
            num_envs=config.data.record_envs,
            device=device,
            rename_keys={"action_value": "teacher_action_value"},
            progress=progress,
        ),
    )

    # 4-5. students: IL only (alpha = 0) and the hybrid
    obs_shape = probe_env.observation_spec["observation"].shape[probe_env.batch_dims :]
    student_configs = {"il": replace(config.student, alpha=0.0), "hybrid": config.student}
    for name, student_config in student_configs.items():
        stage(
            name,
            lambda name=name, student_config=student_config: train_student(
                ExpertDataset.open(rl_path),
                ExpertDataset.open(human_path),
                student_config,
                run.path / "students" / name,
                n_actions=task.n_actions,
                seed=seed,
                device=device,
                logger=logger,
                name=name,
                progress=progress,
            ),
        )

    # 6. evaluation: every agent plays the same number of episodes
    def evaluate_all() -> dict:
        agents = {
            human_label: task.make_human_proxy(seed + 3) if human_dataset is None else None,
            "dqn": greedy(teacher),
        }
        for name, student_config in student_configs.items():
            student = load_student(
                obs_shape,
                task.n_actions,
                student_config,
                run.path / "students" / name,
                device=device,
            )
            agents[name] = greedy_student(student)
        for name, policy in agents.items():
            if policy is None:
                continue  # real human play is evaluated from its recorded episodes
            path = run.path / "rollouts" / name
            if path.exists():
                shutil.rmtree(path)
            record(
                task,
                policy,
                path,
                episodes=config.evaluation.episodes,
                source="human_proxy" if name == "human_proxy" else "agent",
                policy_id=name,
                seed=seed + 1000,
                num_envs=config.evaluation.num_envs,
                device=device,
                exclude_keys=task.eval_exclude_keys,
                required_keys=ROLLOUT_KEYS,
                metadata=task.eval_metadata,
                progress=progress,
            )
        return {"agents": list(agents)}

    stage("evaluate", evaluate_all)

    # 7. the report
    stage(
        "report",
        lambda: write_report(
            run.path, task=task, config=config, human_label=human_label, human_path=human_path
        ),
    )
    logger_shutdown = getattr(logger, "shutdown", None) or getattr(
        getattr(logger, "experiment", None), "finish", None
    )
    if callable(logger_shutdown):
        logger_shutdown()
    probe_env.close()
    return run.path


def greedy_student(student: TensorDictModule) -> Callable[[TensorDictBase], TensorDictBase]:
    """The student acting by the argmax of its logits, dropout off."""
    student.eval()

    def policy(tensordict: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            logits = student(tensordict)["logits"]
        tensordict.set("action", logits.argmax(-1))
        return tensordict

    return policy


def record(
    task: DiscreteTask,
    policy: Callable,
    path: Path,
    *,
    source: str,
    policy_id: str,
    seed: int,
    num_envs: int,
    device: str,
    frames: int | None = None,
    episodes: int | None = None,
    rename_keys: dict | None = None,
    exclude_keys: tuple = ("collector",),
    metadata: dict | None = None,
    required_keys: tuple | None = None,
    progress: bool = True,
) -> ExpertDataset:
    """Plays ``policy`` in ``num_envs`` games until the dataset at ``path`` holds ``frames``
    transitions (or ``episodes`` episodes), appending to what an interrupted run left there."""
    done_frames, done_episodes = 0, 0
    if (path / "meta.json").exists():
        existing = ExpertDataset.open(path)
        done_frames, done_episodes = len(existing), existing.num_episodes
    target, done = (frames, done_frames) if episodes is None else (episodes, done_episodes)
    if done >= target:
        return ExpertDataset.open(path)
    env = task.make_env(num_envs, seed + done_episodes, device)
    collector = Collector(
        env, policy, frames_per_batch=num_envs * 64, total_frames=-1, device=device
    )
    unit = "frame" if episodes is None else "episode"
    bar = tqdm(
        total=target, initial=done, desc=f"record {path.name}", unit=unit, disable=not progress
    )
    with ExpertDataset.writer(
        path,
        source=source,
        env_id=task.env_id,
        policy_id=policy_id,
        metadata=metadata,
        required_keys=required_keys,
    ) as writer:
        recorder = EpisodeRecorder(
            writer,
            exclude_keys=exclude_keys,
            rename_keys=rename_keys,
            max_episodes=None if episodes is None else episodes - done_episodes,
        )
        for batch in collector:
            recorder.extend(batch)
            now = done + (
                recorder.transitions_written if episodes is None else recorder.episodes_written
            )
            bar.update(now - bar.n)
            if now >= target:
                break
    bar.close()
    collector.shutdown()
    return ExpertDataset.open(path)
