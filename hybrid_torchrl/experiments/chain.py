"""The reproduction chain: one list of stages that every env runs, from data to the report.

For every task (:mod:`hybrid_torchrl.experiments.tasks`), in one run folder
(:class:`~hybrid_torchrl.experiments.layout.RunLayout`)::

    human        a person's recording (--human) copied in, else the human proxy recorded
    teacher      the RL teacher trained (DQN or DDPG, the task's method)
    rl_expert    the teacher's greedy play recorded
    <students>   the IL-only student (il, or gail) and the hybrid, one stage each
    evaluate     every agent plays the same evaluation games
    footage      a few episodes per agent with frames a person can judge (where the env has them)
    report       results.csv, report.md, judge.json and charts

What differs between envs is asked of the task's method (how agents are trained and play) and
its report (the table's columns). Each stage is skipped once finished and resumes where a killed
run left it (the ledger and the datasets' and trainers' own resume).

With ``parallel_stages`` > 1 the stages run in processes of their own, as many at once as it
says, each as soon as the stages it reads (:func:`stage_inputs`) have finished: on two cores the
IL-only student trains beside the teacher. Each stage seeds itself and reads only finished
outputs, so the order it runs in changes no result.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import shutil
import signal
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import wait
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import EnvBase, StepCounter

from hybrid_torchrl.algorithms.common import append_transforms
from hybrid_torchrl.collectors import resolve_device
from hybrid_torchrl.data import ROLLOUT_KEYS, ExpertDataset
from hybrid_torchrl.experiments.agents import agent_policies, control_policies
from hybrid_torchrl.experiments.config import load_run_config, to_dict
from hybrid_torchrl.experiments.recording import copy_human_dataset, record
from hybrid_torchrl.experiments.reports import write_report
from hybrid_torchrl.experiments.run import Run, Task
from hybrid_torchrl.experiments.tasks import make_task
from hybrid_torchrl.modules import Policy

__all__ = [
    "evaluate_agent",
    "open_run",
    "record_footage",
    "run_chain",
    "stage_inputs",
    "stage_names",
]

# Seed offsets of the recordings, so that no two stages play the same games.
_HUMAN_SEED_OFFSET = 1
_RL_EXPERT_SEED_OFFSET = 2
_EVALUATION_SEED_OFFSET = 1000


def stage_names(task: Task, config: Any) -> tuple[str, ...]:
    """The chain's stages for ``task``, in order (the order of :func:`stage_inputs`)."""
    return tuple(stage_inputs(task, config))


def stage_inputs(task: Task, config: Any) -> dict[str, tuple[str, ...]]:
    """Each stage, in the chain's order, with the stages whose outputs it reads: with
    ``parallel_stages`` > 1 a stage starts once these have finished."""
    students = task.method.students(config)
    agents = ("human", "teacher", "rl_expert", *students)
    inputs: dict[str, tuple[str, ...]] = {"human": (), "teacher": (), "rl_expert": ("teacher",)}
    for name, alpha in students.items():
        inputs[name] = task.method.student_inputs(alpha)
    inputs["evaluate"] = agents
    inputs["footage"] = agents
    inputs["report"] = (*agents, "evaluate", "footage")
    return inputs


def open_run(
    task: Task,
    config: Any,
    run_dir: str | Path,
    *,
    human_dataset: str | Path | None = None,
    progress: bool = True,
) -> Run:
    """The run context of ``run_dir`` after the checks every call makes before any work.

    Raises:
        ValueError: ``run_dir`` was started with another config, or with the other human source
            (a person's recording vs the proxy).
    """
    human_label = "human" if human_dataset is not None else "human_proxy"
    layout = task.layout(config, run_dir, human_label=human_label)
    layout.check_config(config)
    recorded = layout.recorded_human_label()
    if recorded is not None and recorded != human_label:
        raise ValueError(
            f"{layout.path} was started with {recorded!r} demonstrations; this call uses "
            f"{human_label!r} ({'with' if human_dataset else 'without'} --human): use a new "
            "--run-dir"
        )
    return Run(
        task=task,
        config=config,
        layout=layout,
        device=str(resolve_device(config.device)),
        human_dataset=human_dataset,
        progress=progress,
    )


def run_chain(
    task: Task,
    config: Any,
    run_dir: str | Path,
    *,
    human_dataset: str | Path | None = None,
    progress: bool = True,
) -> Path:
    """Runs (or resumes) every stage of ``task`` in ``run_dir`` and returns the run folder.

    Args:
        task: the env and how it is reproduced.
        config: its validated run config.
        run_dir: the run folder; one started with another config is refused.
        human_dataset: a dataset recorded by a person (source ``"human"``) to use instead of the
            human proxy.
        progress: show progress bars.

    With ``config.parallel_stages`` > 1 each stage runs in a process of its own, which builds
    the registered task of ``config.env.name`` (:data:`~hybrid_torchrl.experiments.tasks.TASKS`)
    from the run's ``config.yaml``: a ``task`` built otherwise needs ``parallel_stages: 1``.
    """
    run = open_run(task, config, run_dir, human_dataset=human_dataset, progress=progress)
    _prepare_process(config)
    if config.needs_gpu and run.device != "cuda":
        print(
            f"[{task.name}] warning: the {config.profile} profile is sized for a GPU; on "
            f"{run.device} it will take very long (see the profile's YAML in "
            f"hybrid_torchrl/experiments/configs/{task.name}/)"
        )
    if config.compute_note:
        print(f"[{task.name}] note: {config.compute_note}")
    if config.parallel_stages > 1:
        _run_stages_at_once(run, config.parallel_stages)
    else:
        work = _stage_work(run)
        for name in stage_names(task, config):
            run.layout.stage(name, work[name], label=task.name)
    return run.layout.path


def _prepare_process(config: Any) -> None:
    """What every process that runs stages sets first."""
    if config.threads:
        torch.set_num_threads(config.threads)
    # Every stage is seeded; deterministic kernels where torch has them (it warns where an op
    # has none, on CUDA), so that one seed gives one result.
    torch.use_deterministic_algorithms(True, warn_only=True)


def _stage_work(run: Run) -> dict[str, Callable[[], Any]]:
    """Each stage's work, by name."""
    work: dict[str, Callable[[], Any]] = {
        "human": lambda: human_demonstrations(run),
        "teacher": lambda: train_teacher(run),
        "rl_expert": lambda: record_rl_expert(run),
        "evaluate": lambda: evaluate_all(run),
        "footage": lambda: record_all_footage(run),
        "report": lambda: write_report(run),
    }
    for name, alpha in run.task.method.students(run.config).items():
        work[name] = lambda name=name, alpha=alpha: train_student(run, name, alpha)
    return work


def _run_stages_at_once(run: Run, slots: int) -> None:
    """Runs the unfinished stages, up to ``slots`` at once, each in a new process as soon as
    its inputs have finished; this process alone writes the ledger. A failed stage lets the
    running ones finish, starts no others, and raises."""
    task, layout = run.task, run.layout
    label = task.name
    names = stage_names(task, run.config)
    inputs = stage_inputs(task, run.config)
    done = set(layout.finished())
    for name in names:
        if name in done:
            print(f"[{label}] {name}: already finished, skipped")
    waiting = [name for name in names if name not in done]
    context = multiprocessing.get_context("spawn")  # no forked torch threads or TORCS sockets
    torchrl_level = logging.getLogger("torchrl").level  # the CLI's quieter torchrl, in each
    running: dict[Any, tuple[str, Any, float]] = {}  # process -> name, result pipe, start
    failed: list[str] = []
    reasons: list[str] = []
    only_bad_input = True  # what the sequential chain raises as ValueError
    try:
        while waiting or running:
            ready = [name for name in waiting if set(inputs[name]) <= done]
            while ready and not failed and len(running) < slots:
                name = ready.pop(0)
                waiting.remove(name)
                receiver, sender = context.Pipe(duplex=False)
                process = context.Process(
                    target=_stage_process,
                    args=(
                        str(layout.path),
                        run.human_dataset,
                        name,
                        sender,
                        torchrl_level,
                        os.getpid(),
                    ),
                    name=f"{label}-{name}",
                )
                beside = ", ".join(other for other, _, _ in running.values())
                print(f"[{label}] {name} ..." + (f" (beside {beside})" if beside else ""))
                process.start()
                sender.close()
                running[process] = (name, receiver, time.monotonic())
            if not running:
                if failed:
                    break
                raise RuntimeError(  # cannot happen while stage_inputs names earlier stages
                    f"stages {waiting} wait for inputs that no stage makes: {inputs}"
                )
            ended = set(wait([process.sentinel for process in running]))
            for process in [process for process in running if process.sentinel in ended]:
                name, receiver, started = running.pop(process)
                process.join()
                answer = receiver.recv() if process.exitcode == 0 and receiver.poll() else {}
                receiver.close()
                if "facts" not in answer:
                    failed.append(name)
                    only_bad_input = only_bad_input and "bad_input" in answer
                    reasons.append(
                        f"{name}: {answer['bad_input']}"
                        if "bad_input" in answer
                        else f"{name}: exit code {process.exitcode}; its error is printed above"
                    )
                    continue
                facts = answer["facts"]
                seconds = round(time.monotonic() - started, 2)
                layout.mark(name, seconds=seconds, **facts)
                done.add(name)
                print(f"[{label}] {name} finished in {seconds:.0f} s")
    finally:
        for process in running:  # interrupted: the running stages resume on the next call
            process.terminate()
            process.join()
    if failed:
        message = (
            f"stage(s) {', '.join(failed)} failed, {', '.join(waiting) or 'no stage'} not "
            "started" + "".join(f"\n{line}" for line in reasons)
        )
        raise (ValueError if only_bad_input else RuntimeError)(message)


def _stage_process(
    run_dir: str, human_dataset: Any, name: str, result: Any, torchrl_level: int, parent: int
) -> None:
    """A stage in a process of its own: the run as its config.yaml says, then the stage's work.
    Sends ``{"facts": ...}`` back, or ``{"bad_input": message}`` for the bad input that the
    sequential chain reports as an error (ValueError, FileNotFoundError); any other error
    prints its traceback and ends the process with a non-zero code."""
    _end_with(parent)
    logging.getLogger("torchrl").setLevel(torchrl_level)
    config = load_run_config(Path(run_dir) / "config.yaml")
    task = make_task(config)
    run = open_run(task, config, run_dir, human_dataset=human_dataset, progress=False)
    _prepare_process(config)
    try:
        facts = _stage_work(run)[name]()
    except (ValueError, FileNotFoundError) as error:
        result.send({"bad_input": str(error)})
    else:
        result.send({"facts": facts if isinstance(facts, dict) else {}})
    result.close()


def _end_with(parent: int) -> None:
    """Ends this process when the chain's process ``parent`` is gone (killed, say): the next
    call resumes the stage, and must not find this one still writing to it."""
    with contextlib.suppress(OSError, AttributeError):  # Linux: the kernel sends the signal
        ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # gone already
        os._exit(1)

    def watch() -> None:  # elsewhere: look twice a second
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="end-with-chain", daemon=True).start()


_PR_SET_PDEATHSIG = 1


# -- stages -------------------------------------------------------------------------------------


def human_demonstrations(run: Run) -> dict[str, Any]:
    """The first stage: a person's recording (``--human``) copied in, else the task's scripted
    human proxy recorded, labelled ``human_proxy``."""
    task, layout = run.task, run.layout
    if run.human_dataset is not None:
        copied = copy_human_dataset(run.human_dataset, layout.human_data, task.env_id)
        if task.check_human is not None:
            task.check_human(copied)
        return {"source": "human", "copied_from": str(run.human_dataset)}
    dataset = record(
        task.make_env,
        task.env_id,
        task.make_human_proxy(run.seed),
        layout.human_data,
        source="human_proxy",
        policy_id=f"{task.name}-human-proxy",
        seed=run.seed + _HUMAN_SEED_OFFSET,
        num_envs=run.config.data.record_envs,
        device="cpu",
        metadata={**task.metadata, **task.human_proxy_metadata},
        progress=run.progress,
        **task.method.demonstrations(run.config, "human"),
    )
    return {"source": "human_proxy", "episodes": dataset.num_episodes, "frames": len(dataset)}


def train_teacher(run: Run) -> dict[str, Any]:
    with run.logger(run.layout.teacher) as logger:
        return run.task.method.train_teacher(run, logger)


def record_rl_expert(run: Run) -> dict[str, Any]:
    """The teacher's greedy play, recorded as ``rl_expert`` demonstrations."""
    task, method = run.task, run.task.method
    env = run.probe_env()
    try:
        teacher = method.load_teacher(run, env, run.device)
    finally:
        env.close()
    dataset = record(
        task.make_env,
        task.env_id,
        method.teacher_policy(run, teacher),
        run.layout.rl_expert_data,
        source="rl_expert",
        policy_id=f"{task.name}-{method.teacher}",
        seed=run.seed + _RL_EXPERT_SEED_OFFSET,
        num_envs=run.config.data.record_envs,
        device=run.device,
        rename_keys=method.rl_expert_rename or None,
        metadata=task.metadata,
        progress=run.progress,
        **method.demonstrations(run.config, "rl_expert"),
    )
    return {"episodes": dataset.num_episodes, "frames": len(dataset)}


def train_student(run: Run, name: str, alpha: float) -> dict[str, Any]:
    with run.logger(name) as logger:
        return run.task.method.train_student(
            run, alpha, run.layout.student_dir(name), name=name, logger=logger
        )


def evaluation_facts(run: Run, episodes: int) -> dict[str, Any]:
    """The settings that make the evaluation games: stored with every rollout, so that
    rollouts of other settings are played again rather than appended to."""
    facts = to_dict(run.config.evaluation)
    facts.pop("clip_episodes", None)  # footage, not rollouts
    return {**facts, "episodes": episodes, "seed": run.seed + _EVALUATION_SEED_OFFSET}


def evaluate_agent(
    run: Run, name: str, policy: Policy, path: Path, *, episodes: int | None = None
) -> ExpertDataset:
    """Records ``policy``'s evaluation episodes at ``path``: every agent plays the same games
    (the run's evaluation seed), ``evaluation.episodes`` of them unless ``episodes`` says
    otherwise, and the rollouts keep what the report reads.

    A killed evaluation resumes (the finished episodes are kept); rollouts made with other
    evaluation settings (``hybrid-torchrl evaluate RUN --episodes N``) are played again.
    """
    task, config = run.task, run.config
    episodes = config.evaluation.episodes if episodes is None else episodes
    facts = evaluation_facts(run, episodes)
    if (path / "meta.json").exists():
        stored = ExpertDataset.open(path, verify=False).user_metadata.get("evaluation")
        if stored != facts:
            shutil.rmtree(path)
    is_proxy = name == "human_proxy"
    return record(
        task.eval_env,
        task.env_id,
        policy,
        path,
        episodes=episodes,
        source="human_proxy" if is_proxy else "agent",
        policy_id=name,
        seed=facts["seed"],
        num_envs=config.evaluation.num_envs,
        device=run.device,
        exclude_keys=task.eval_exclude_keys,
        required_keys=ROLLOUT_KEYS,
        metadata={
            **task.metadata,
            **task.rollout_metadata,
            **(task.human_proxy_metadata if is_proxy else {}),
            "evaluation": facts,
        },
        progress=run.progress,
    )


def evaluate_all(run: Run) -> dict[str, Any]:
    """Every agent plays ``evaluation.episodes`` games into ``rollouts/<agent>/``, and each
    control agent ``c2st.control_episodes`` into ``controls/<control>/``."""
    layout = run.layout
    episodes = {}
    for name, policy in agent_policies(run).items():
        if policy is None:
            continue  # a person's play is evaluated from its recorded episodes
        episodes[name] = evaluate_agent(run, name, policy, layout.rollouts(name)).num_episodes
    controls = {}
    for name, policy in control_policies(run).items():
        dataset = evaluate_agent(
            run, name, policy, layout.controls(name), episodes=run.config.c2st.control_episodes
        )
        controls[name] = dataset.num_episodes
    return {"agents": list(layout.agents), "episodes": episodes, "controls": controls}


def footage_steps(run: Run) -> int | None:
    """Steps per footage episode, or ``None`` when the task records no footage."""
    task = run.task
    if task.make_footage_env is None or run.config.evaluation.clip_episodes == 0:
        return None
    fps = task.rollout_metadata.get("fps")
    seconds = footage_seconds(run)
    if not fps or fps <= 0 or not seconds > 0:
        raise ValueError(
            f"task {task.name!r}: footage needs rollout_metadata['fps'] > 0 and "
            f"footage_seconds > 0, got {task.rollout_metadata!r} and {seconds!r}"
        )
    return max(1, round(seconds * fps))


def footage_seconds(run: Run) -> float:
    """Seconds of play per footage episode: ``evaluation.footage_seconds``, else the task's."""
    seconds = run.config.evaluation.footage_seconds
    return run.task.footage_seconds if seconds is None else seconds


def record_footage(run: Run, name: str, policy: Policy, path: Path) -> ExpertDataset | None:
    """``evaluation.clip_episodes`` episodes of ``policy`` with frames a person can judge, at
    ``path``, each cut after :func:`footage_seconds` of play; the games are the rollouts' first
    ones. ``None`` (and nothing written) when the task has no footage env or none is asked."""
    task = run.task
    max_steps = footage_steps(run)
    if max_steps is None:
        return None
    if path.exists():
        shutil.rmtree(path)  # footage is short: a killed stage records it again whole
    return record(
        _TruncatedEnv(task.make_footage_env, max_steps),
        task.env_id,
        policy,
        path,
        episodes=run.config.evaluation.clip_episodes,
        source="human_proxy" if name == "human_proxy" else "agent",
        policy_id=name,
        seed=run.seed + _EVALUATION_SEED_OFFSET,
        num_envs=1,
        device=run.device,
        exclude_keys=task.footage_exclude_keys,
        required_keys=ROLLOUT_KEYS,
        metadata={
            **task.metadata,
            **task.rollout_metadata,
            "footage": True,
            "footage_seconds": footage_seconds(run),
            "footage_max_steps": max_steps,
        },
        progress=run.progress,
    )


def record_all_footage(run: Run) -> dict[str, Any]:
    """Footage of every agent (:func:`record_footage`), for the blind test's clips."""
    if footage_steps(run) is None:
        why = (
            "no footage env: clips render from the rollouts' state"
            if run.task.make_footage_env is None
            else "evaluation.clip_episodes is 0"
        )
        return {"agents": [], "why": why}
    recorded = []
    for name, policy in agent_policies(run).items():
        if policy is not None:
            record_footage(run, name, policy, run.layout.footage(name))
            recorded.append(name)
    return {"agents": recorded}


class _TruncatedEnv:
    """``make_env`` whose episodes are cut after ``max_steps`` steps (picklable)."""

    def __init__(self, make_env: Callable[[int, int, str], EnvBase], max_steps: int) -> None:
        self.make_env, self.max_steps = make_env, max_steps

    def __call__(self, num_envs: int, seed: int, device: str) -> EnvBase:
        return append_transforms(
            self.make_env(num_envs, seed, device), StepCounter(max_steps=self.max_steps)
        )
