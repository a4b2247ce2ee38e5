"""Teacher selection: greedy validation episodes during training, and the best network kept.

An RL teacher's greedy score swings from one stretch of training to the next (DQN's Q-values,
DDPG's actor after a bad update), so the network a run ends with can be far from the best it
passed through. :class:`ValidationSchedule` plays ``episodes`` greedy validation episodes every
``every`` frames and once at the end, on seeds apart from the pipeline's recording and
evaluation seeds, records each score in ``out_dir/evaluations.json`` and keeps the weights of
the best one (:class:`Selection`); the trainers save those as the teacher. Both are part of the
training checkpoint, so a killed run resumes with its evaluations and its best network.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from torch import nn

from hybrid_torchrl.algorithms.common import EnvFactory
from hybrid_torchrl.modules import deterministic_policy

__all__ = ["VALIDATION_SEED_OFFSET", "Selection", "ValidationSchedule", "greedy_return"]

VALIDATION_SEED_OFFSET = 10_000
"""Validation episodes are seeded from ``seed + VALIDATION_SEED_OFFSET``: apart from the seeds
of recording (``seed``, ``seed + 1``, ...) and of the evaluation games."""


def greedy_return(
    make_env: EnvFactory,
    actor: nn.Module,
    episodes: int,
    *,
    seed: int,
    device: str | torch.device = "cpu",
    max_envs: int = 8,
) -> float:
    """Mean return of ``actor``'s deterministic play (:func:`deterministic_policy`) over the
    first ``episodes`` episodes that end, in ``min(episodes, max_envs)`` envs at a time seeded
    from ``seed``."""
    num_envs = min(episodes, max_envs)
    env = make_env(num_envs, seed, device)
    policy = deterministic_policy(actor)
    returns: list[float] = []
    running = torch.zeros(num_envs)
    try:
        tensordict = env.reset()
        while len(returns) < episodes:
            tensordict = env.step(policy(tensordict))
            running += tensordict["next", "reward"].reshape(num_envs).cpu()
            done = tensordict["next", "done"].reshape(num_envs).cpu()
            returns += running[done].tolist()
            running[done] = 0.0
            tensordict = env.step_mdp(tensordict)
            if done.any():
                if num_envs == 1 and env.batch_size == ():
                    tensordict = env.reset()
                else:
                    reset = done.reshape(*env.batch_size, 1)
                    tensordict = env.reset(tensordict.set("_reset", reset))
    finally:
        env.close()
    return sum(returns[:episodes]) / episodes


class Selection:
    """The greedy evaluations of a training run and the weights of the best one."""

    def __init__(self, out_dir: Path, actor: nn.Module) -> None:
        self.file = Path(out_dir) / "evaluations.json"
        self.actor = actor
        self.scores: list[tuple[int, float]] = []
        self.best: dict[str, Any] | None = None

    def load_state_dict(self, state: dict[str, Any] | None) -> None:
        if state:
            self.scores = [(int(f), float(s)) for f, s in state["scores"]]
            self.best = state["best"]

    def evaluated(self, frames: int) -> bool:
        return any(f == frames for f, _ in self.scores)

    def add(self, frames: int, score: float) -> None:
        self.scores.append((frames, score))
        if self.best is None or score > self.best["score"]:
            weights = {k: v.detach().clone() for k, v in self.actor.state_dict().items()}
            self.best = {"frames": frames, "score": score, "weights": weights}
        best = {"frames": self.best["frames"], "score": self.best["score"]}
        self.file.write_text(json.dumps({"evaluations": self.scores, "best": best}, indent=2))

    def best_weights(self) -> dict[str, torch.Tensor]:
        return self.actor.state_dict() if self.best is None else self.best["weights"]

    def state_dict(self) -> dict[str, Any]:
        return {"scores": self.scores, "best": self.best}


class ValidationSchedule:
    """When a trainer plays its validation episodes, and what it keeps.

    Args:
        out_dir: the trainer's folder (``evaluations.json`` goes there).
        actor: the network whose deterministic play is scored and whose best weights are kept.
        make_env: the env factory of the validation episodes (whole episodes).
        every: frames between evaluations; 0: none, the teacher is the last network.
        episodes: episodes per evaluation.
        seed: the trainer's seed (validation seeds start at ``seed + VALIDATION_SEED_OFFSET``).
        device: where the env and the actor run.
        max_envs: envs stepped at once (1 for a simulator that runs one race at a time).
        metric: the name logged for each score.
    """

    def __init__(
        self,
        out_dir: Path,
        actor: nn.Module,
        make_env: EnvFactory,
        *,
        every: int,
        episodes: int,
        seed: int,
        device: str | torch.device,
        max_envs: int = 8,
        metric: str = "train/greedy_score",
    ) -> None:
        self.selection = Selection(out_dir, actor)
        self.actor, self.make_env = actor, make_env
        self.every, self.episodes, self.seed, self.device = every, episodes, seed, device
        self.max_envs, self.metric = max_envs, metric
        self.next_eval: int | None = None

    def start(self, frames_done: int) -> None:
        """Schedules the next evaluation after ``frames_done`` (a fresh or a resumed run)."""
        every = self.every
        self.next_eval = (frames_done // every + 1) * every if every else None

    def after_batch(self, frames_done: int) -> dict[str, float]:
        """Evaluates when an evaluation is due; returns what to log."""
        if self.next_eval is None or frames_done < self.next_eval:
            return {}
        self.next_eval += self.every
        return self.evaluate(frames_done)

    def evaluate(self, frames_done: int) -> dict[str, float]:
        """Evaluates now, unless off or already done at ``frames_done``; returns what to log."""
        if not self.every or self.selection.evaluated(frames_done):
            return {}
        score = greedy_return(
            self.make_env,
            self.actor,
            self.episodes,
            seed=self.seed + VALIDATION_SEED_OFFSET,
            device=self.device,
            max_envs=self.max_envs,
        )
        self.selection.add(frames_done, score)
        return {self.metric: score}

    def best_weights(self) -> dict[str, torch.Tensor]:
        """The best evaluated network's weights (the last network's without evaluations)."""
        return self.selection.best_weights()
