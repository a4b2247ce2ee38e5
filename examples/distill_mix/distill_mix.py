"""DistillMixLoss on CartPole-v1: a DQN teacher and a scripted human proxy, distilled into one
student (Dossa et al., section III).

    python examples/distill_mix/distill_mix.py                  # full size
    python examples/distill_mix/distill_mix.py profile=smoke    # CI size, well under a minute

Steps: train a torchrl ``DQNLoss`` teacher; record its greedy episodes (with its Q-values) and
those of a scripted, noisy human proxy into two ``ExpertDataset`` folders with
``record_episodes``; train a student on both datasets' replay buffers with ``DistillMixLoss``;
evaluate the teacher, the proxy, the student and a random policy. Everything goes into Hydra's
run folder: ``datasets/``, ``logs/`` and ``results.json``.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import hydra
import torch
from distill_mix_utils import evaluate, make_env, make_human_proxy, make_student, make_teacher
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import EGreedyModule
from torchrl.objectives import DQNLoss, SoftUpdate

from hybrid_torchrl.data import record_episodes
from hybrid_torchrl.objectives import DistillMixLoss
from hybrid_torchrl.trainers import ScoreHook, close_logger, make_logger


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    out = Path(HydraConfig.get().runtime.output_dir)
    logger = make_logger(
        cfg.logger.backend,
        exp_name=cfg.logger.exp_name,
        log_dir=out / "logs",
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    env_name = cfg.env.name
    start = time.perf_counter()

    # --- 1. the RL teacher: torchrl's DQN -------------------------------------------------------
    env = make_env(env_name, cfg.seed)
    teacher = make_teacher(env, cfg.teacher.num_cells)
    greedy = EGreedyModule(
        env.action_spec,
        eps_init=cfg.teacher.eps_init,
        eps_end=cfg.teacher.eps_end,
        annealing_num_steps=cfg.teacher.annealing_frames,
    )
    dqn_loss = DQNLoss(teacher, action_space=env.action_spec, delay_value=True)
    dqn_loss.make_value_estimator(gamma=cfg.teacher.gamma)
    target_updater = SoftUpdate(dqn_loss, eps=cfg.teacher.target_eps)
    dqn_optim = torch.optim.Adam(dqn_loss.parameters(), lr=cfg.teacher.lr)
    replay = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.teacher.buffer_size), batch_size=cfg.teacher.batch_size
    )
    collector = Collector(
        lambda: make_env(env_name, cfg.seed),
        TensorDictSequential(teacher, greedy),
        frames_per_batch=cfg.teacher.frames_per_batch,
        total_frames=cfg.teacher.total_frames,
        init_random_frames=cfg.teacher.init_random_frames,
    )
    collector.set_seed(cfg.seed)
    teacher_scores = ScoreHook(prefix="teacher/score", logger=logger)
    frames = 0
    for batch in collector:
        frames += batch.numel()
        replay.extend(batch.reshape(-1))
        greedy.step(batch.numel())
        teacher_scores(batch, step=frames)
        if frames < cfg.teacher.init_random_frames:
            continue
        for _ in range(cfg.teacher.updates_per_batch):
            loss = dqn_loss(replay.sample())
            dqn_optim.zero_grad()
            loss["loss"].backward()
            dqn_optim.step()
            target_updater.step()
        logger.log_scalar("teacher/loss", float(loss["loss"].detach()), step=frames)
    collector.shutdown()
    print(f"teacher: {frames} frames in {time.perf_counter() - start:.1f} s")

    # --- 2. the two datasets: teacher rollouts and a scripted human proxy -----------------------
    rl_expert = record_episodes(
        lambda: make_env(env_name, cfg.seed + 1),
        teacher,
        out / "datasets" / "rl_expert",
        episodes=cfg.data.episodes,
        source="rl_expert",
        env_id=env_name,
        policy_id="dqn_teacher",
        # The teacher's Q-values travel with its states: DistillMixLoss reads them there.
        rename_keys={"action_value": "teacher_action_value"},
        max_frames_per_traj=cfg.env.max_episode_steps,
    )
    human_proxy = record_episodes(
        lambda: make_env(env_name, cfg.seed + 2),
        make_human_proxy(cfg.data.proxy_lookahead, cfg.data.proxy_noise, cfg.seed),
        out / "datasets" / "human_proxy",
        episodes=cfg.data.episodes,
        source="human_proxy",
        env_id=env_name,
        policy_id="scripted_angle_rule",
        metadata={"lookahead": cfg.data.proxy_lookahead, "noise": cfg.data.proxy_noise},
        max_frames_per_traj=cfg.env.max_episode_steps,
    )
    print(f"datasets: {rl_expert!r}\n          {human_proxy!r}")
    print(f"datasets recorded at {time.perf_counter() - start:.1f} s")

    # --- 3. the student: DistillMixLoss on both datasets' replay buffers ------------------------
    student, student_policy = make_student(env, cfg.student.num_cells)
    mix_loss = DistillMixLoss(student, alpha=cfg.student.alpha, temperature=cfg.student.temperature)
    # The loss's human group is named after the data it holds: a proxy, not a person.
    mix_loss.set_keys(human="human_proxy")
    student_optim = torch.optim.Adam(mix_loss.parameters(), lr=cfg.student.lr)
    generator = torch.Generator().manual_seed(cfg.seed)
    rl_buffer = rl_expert.replay_buffer(cfg.student.batch_size, generator=generator)
    proxy_buffer = human_proxy.replay_buffer(cfg.student.batch_size, generator=generator)
    for step in range(1, cfg.student.steps + 1):
        batch = TensorDict(
            {"rl_expert": rl_buffer.sample(), "human_proxy": proxy_buffer.sample()}, batch_size=[]
        )
        out_td = mix_loss(batch)
        loss = out_td["loss_distill"] + out_td["loss_imitation"]
        student_optim.zero_grad()
        loss.backward()
        student_optim.step()
        if step % cfg.student.log_every == 0 or step == cfg.student.steps:
            for key, value in out_td.detach().items():
                logger.log_scalar(f"student/{key}", float(value), step=step)

    print(f"student trained at {time.perf_counter() - start:.1f} s")

    # --- 4. evaluation: teacher, proxy, student and a random policy ----------------------------
    eval_env = make_env(env_name, cfg.seed + 1000)
    returns = {
        "teacher": evaluate(eval_env, teacher, cfg.eval.episodes, cfg.env.max_episode_steps),
        "student": evaluate(eval_env, student_policy, cfg.eval.episodes, cfg.env.max_episode_steps),
        "random": evaluate(eval_env, None, cfg.eval.episodes, cfg.env.max_episode_steps),
        # The proxy's own episodes, as recorded.
        "human_proxy": human_proxy.episode_returns,
    }
    results = {
        "env": env_name,
        "seed": cfg.seed,
        "alpha": cfg.student.alpha,
        **{
            name: {"mean_return": statistics.fmean(values), "returns": values}
            for name, values in returns.items()
        },
    }
    for name in ("teacher", "human_proxy", "student", "random"):
        mean = results[name]["mean_return"]
        print(f"{name:>12}: mean return {mean:7.1f}")
        logger.log_scalar(f"eval/{name}_mean_return", mean, step=cfg.student.steps)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    print(f"done in {time.perf_counter() - start:.1f} s; results in {out / 'results.json'}")
    close_logger(logger)


if __name__ == "__main__":
    main()
