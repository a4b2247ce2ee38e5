"""MixedGAILLoss on Pendulum-v1: PPO whose reward is a discriminator trained against an
alpha-mixture of two expert datasets (Dossa et al., Eq. (1)).

    python examples/mixed_gail/mixed_gail.py                  # full size
    python examples/mixed_gail/mixed_gail.py profile=smoke    # CI size, well under a minute
    python examples/mixed_gail/mixed_gail.py logger.backend=tensorboard   # or wandb (offline)

Steps: record episodes of a scripted swing-up controller (``rl_expert``) and of the same
controller played badly (``human_proxy``) with ``record_episodes``; collect with a torchrl
``Collector`` whose ``postproc`` is ``DiscriminatorReward`` (the discriminator's reward replaces
the env's; the env's stays at ``("next", "env_reward")`` and in RewardSum's episode return); for
each batch, train the discriminator with ``MixedGAILLoss`` on the batch and both datasets, then
the policy with torchrl's ``ClipPPOLoss``. ``ScoreHook`` logs the env score (``train/score/*``)
and ``DiscriminatorAccuracyHook`` the discriminator (``disc/*``). Everything goes into Hydra's
run folder: ``datasets/``, ``logs/`` and ``results.json``.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from pendulum_utils import (
    evaluate,
    make_controller,
    make_discriminator,
    make_env,
    make_ppo_models,
)
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SamplerWithoutReplacement, TensorDictReplayBuffer
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from hybrid_torchrl.data import record_episodes
from hybrid_torchrl.objectives import DiscriminatorReward, MixedGAILLoss
from hybrid_torchrl.trainers import (
    DiscriminatorAccuracyHook,
    ScoreHook,
    close_logger,
    make_logger,
    run_dir,
)


@hydra.main(config_path=".", config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.num_threads)
    torch.manual_seed(cfg.seed)
    out = Path(HydraConfig.get().runtime.output_dir)
    start = time.perf_counter()
    logger = make_logger(
        cfg.logger.backend,
        exp_name=cfg.logger.exp_name,
        log_dir=out / "logs",
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    env_name, max_steps = cfg.env.name, cfg.env.max_episode_steps

    # --- 1. two expert datasets: a scripted expert and a scripted human proxy -------------------
    datasets = {}
    for offset, (source, controller) in enumerate(cfg.experts.items(), start=1):
        datasets[source] = record_episodes(
            lambda offset=offset: make_env(env_name, cfg.seed + offset),
            make_controller(**controller, seed=cfg.seed + offset),
            out / "datasets" / source,
            episodes=cfg.experts_episodes,
            source=source,
            env_id=env_name,
            policy_id="energy_swing_up",
            metadata=dict(controller),
        )
        print(f"{datasets[source]!r}")
    generator = torch.Generator().manual_seed(cfg.seed)
    expert_buffers = {
        source: dataset.replay_buffer(cfg.gail.batch_size, generator=generator)
        for source, dataset in datasets.items()
    }

    # --- 2. networks, losses, collector -------------------------------------------------------
    env = make_env(env_name, cfg.seed)
    actor, critic = make_ppo_models(env, cfg.ppo.num_cells)
    discriminator = make_discriminator(env, cfg.gail.num_cells)
    disc_loss = MixedGAILLoss(
        discriminator,
        alpha=cfg.gail.alpha,
        entropy_coef=cfg.gail.entropy_coef,
        use_grad_penalty=cfg.gail.use_grad_penalty,
    )
    # The loss's human group is named after the data it holds: a proxy, not a person.
    disc_loss.set_keys(human="human_proxy")
    disc_optim = torch.optim.Adam(disc_loss.parameters(), lr=cfg.gail.lr)

    ppo_loss = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=cfg.ppo.clip_epsilon,
        entropy_coeff=cfg.ppo.entropy_coeff,
        critic_coeff=cfg.ppo.critic_coeff,
        normalize_advantage=True,
    )
    advantage = GAE(gamma=cfg.ppo.gamma, lmbda=cfg.ppo.lmbda, value_network=critic)
    ppo_optim = torch.optim.Adam(ppo_loss.parameters(), lr=cfg.ppo.lr)
    minibatches = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.collector.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=cfg.ppo.minibatch_size,
    )

    collector = Collector(
        lambda: make_env(env_name, cfg.seed),
        actor,
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=cfg.collector.total_frames,
        # The discriminator's reward replaces the env's in every collected batch.
        postproc=DiscriminatorReward(discriminator, kind=cfg.gail.reward_kind),
    )
    collector.set_seed(cfg.seed)
    score_hook = ScoreHook(logger=logger)
    disc_hook = DiscriminatorAccuracyHook(logger=logger)

    # --- 3. the loop ----------------------------------------------------------------------------
    frames = 0
    for batch in collector:
        frames += batch.numel()
        score_hook(batch, step=frames)

        # The discriminator: collected pairs against the alpha-mixture of the two datasets.
        flat = batch.reshape(-1)
        disc_outputs = []
        for _ in range(cfg.gail.steps_per_batch):
            rows = torch.randint(flat.batch_size[0], (cfg.gail.batch_size,), generator=generator)
            sample = TensorDict(
                {
                    "policy": flat[rows].select("observation", "action"),
                    **{source: buffer.sample() for source, buffer in expert_buffers.items()},
                },
                batch_size=[],
            )
            disc_out = disc_loss(sample)
            loss = disc_out["loss_discriminator"] + disc_out.get("loss_gp", 0.0)
            disc_optim.zero_grad()
            loss.backward()
            disc_optim.step()
            disc_outputs.append(disc_out.detach())
        disc_hook(torch.stack(disc_outputs).mean(0), step=frames)

        # The policy: PPO on the discriminator's reward.
        for _ in range(cfg.ppo.epochs):
            with torch.no_grad():
                advantage(batch)
            minibatches.extend(batch.reshape(-1))
            for minibatch in minibatches:
                ppo_out = ppo_loss(minibatch)
                loss = ppo_out["loss_objective"] + ppo_out["loss_critic"] + ppo_out["loss_entropy"]
                ppo_optim.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(ppo_loss.parameters(), cfg.ppo.max_grad_norm)
                ppo_optim.step()
        for key in ("loss_objective", "loss_critic", "entropy"):
            logger.log_scalar(f"train/{key}", float(ppo_out[key].detach()), step=frames)
        collector.update_policy_weights_()
    collector.shutdown()
    print(f"trained on {frames} frames in {time.perf_counter() - start:.1f} s")

    # --- 4. evaluation: env return of the policy against a random one and the datasets ---------
    eval_env = make_env(env_name, cfg.seed + 1000)
    returns = {
        "policy": evaluate(eval_env, actor, cfg.eval.episodes, max_steps),
        "random": evaluate(eval_env, None, cfg.eval.episodes, max_steps),
        **{source: dataset.episode_returns for source, dataset in datasets.items()},
    }
    results = {
        "env": env_name,
        "seed": cfg.seed,
        "alpha": cfg.gail.alpha,
        "frames": frames,
        "logs": str(run_dir(logger)),
        **{
            name: {"mean_return": statistics.fmean(values), "returns": values}
            for name, values in returns.items()
        },
    }
    for name, values in returns.items():
        mean = statistics.fmean(values)
        print(f"{name:>12}: mean return {mean:8.1f}")
        logger.log_scalar(f"eval/{name}_mean_return", mean, step=frames)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    close_logger(logger)
    print(f"done in {time.perf_counter() - start:.1f} s; results in {out / 'results.json'}")


if __name__ == "__main__":
    main()
