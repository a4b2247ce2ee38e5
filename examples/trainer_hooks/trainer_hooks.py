"""The project's losses and hooks inside torchrl's own ``Trainer``, on Pendulum-v1.

    python examples/trainer_hooks/trainer_hooks.py                  # full size
    python examples/trainer_hooks/trainer_hooks.py profile=smoke    # CI size, well under a minute

The same GAIL as examples/mixed_gail, written as Trainer stages instead of a hand-written loop:
``DiscriminatorReward`` is a ``"batch_process"`` op, the advantage a ``"pre_epoch"`` op,
torchrl's ``BatchSubSampler`` cuts minibatches, and one loss module returns ``ClipPPOLoss``'s and
``MixedGAILLoss``'s terms (the Trainer back-propagates the sum of every ``loss_*``; the policy
and the discriminator have separate parameters, so each term trains its own network).
``ScoreHook().register(trainer)`` and ``DiscriminatorAccuracyHook().register(trainer)`` log
through the Trainer's logger (which also logs every loss output under its own name). Everything
goes into Hydra's run folder: ``datasets/``, ``logs/`` and ``results.json``.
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
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import TensorDictReplayBuffer
from torchrl.objectives import ClipPPOLoss, LossModule
from torchrl.objectives.value import GAE
from torchrl.trainers import (
    BatchSubSampler,
    DefaultOptimizationStepper,
    Trainer,
    UpdateWeights,
)

from hybrid_torchrl.data import record_episodes
from hybrid_torchrl.objectives import DiscriminatorReward, MixedGAILLoss
from hybrid_torchrl.trainers import (
    DiscriminatorAccuracyHook,
    ScoreHook,
    close_logger,
    make_logger,
    run_dir,
)


class PPOWithDiscriminatorLoss(LossModule):
    """One loss module for the Trainer: ClipPPOLoss on a minibatch of collected steps, and
    MixedGAILLoss on the same steps' (observation, action) pairs against fresh samples of the
    expert datasets. Its output holds both losses' terms and diagnostics."""

    def __init__(
        self,
        ppo_loss: ClipPPOLoss,
        disc_loss: MixedGAILLoss,
        expert_buffers: dict[str, TensorDictReplayBuffer],
    ) -> None:
        super().__init__()
        self.ppo_loss = ppo_loss
        self.disc_loss = disc_loss
        self.expert_buffers = expert_buffers

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        out = self.ppo_loss(tensordict)
        pairs = TensorDict(
            {
                "policy": tensordict.reshape(-1).select("observation", "action"),
                **{source: buffer.sample() for source, buffer in self.expert_buffers.items()},
            },
            batch_size=[],
        )
        out.update(self.disc_loss(pairs))
        return out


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
    generator = torch.Generator().manual_seed(cfg.seed)
    expert_buffers = {
        source: dataset.replay_buffer(cfg.gail.batch_size, generator=generator)
        for source, dataset in datasets.items()
    }

    # --- 2. networks and the one loss module ----------------------------------------------------
    env = make_env(env_name, cfg.seed)
    actor, critic = make_ppo_models(env, cfg.ppo.num_cells)
    discriminator = make_discriminator(env, cfg.gail.num_cells)
    disc_loss = MixedGAILLoss(discriminator, alpha=cfg.gail.alpha)
    # The loss's human group is named after the data it holds: a proxy, not a person.
    disc_loss.set_keys(human="human_proxy")
    ppo_loss = ClipPPOLoss(
        actor,
        critic,
        clip_epsilon=cfg.ppo.clip_epsilon,
        entropy_coeff=cfg.ppo.entropy_coeff,
        critic_coeff=cfg.ppo.critic_coeff,
        normalize_advantage=True,
    )
    loss_module = PPOWithDiscriminatorLoss(ppo_loss, disc_loss, expert_buffers)
    advantage = GAE(gamma=cfg.ppo.gamma, lmbda=cfg.ppo.lmbda, value_network=critic)

    # --- 3. torchrl's Trainer, its stages and the project's hooks -------------------------------
    collector = Collector(
        lambda: make_env(env_name, cfg.seed),
        actor,
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=cfg.collector.total_frames,
    )
    collector.set_seed(cfg.seed)
    trainer = Trainer(
        collector=collector,
        total_frames=cfg.collector.total_frames,
        frame_skip=1,
        optim_steps_per_batch=cfg.trainer.optim_steps_per_batch,
        num_epochs=cfg.trainer.epochs,
        loss_module=loss_module,
        optimizer=torch.optim.Adam(loss_module.parameters(), lr=cfg.trainer.lr),
        # Back-propagates the sum of every "loss_*" output, then clips and steps.
        optimization_stepper=DefaultOptimizationStepper(),
        logger=logger,
        clip_norm=cfg.trainer.max_grad_norm,
        progress_bar=cfg.trainer.progress_bar,
        # Every value the hooks return is logged (a positive interval skips some batches).
        log_interval=0,
    )
    # The discriminator's reward replaces the env's (kept at ("next", "env_reward")).
    trainer.register_op("batch_process", DiscriminatorReward(discriminator))

    def add_advantage(batch: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            return advantage(batch)

    trainer.register_op("pre_epoch", add_advantage)
    BatchSubSampler(batch_size=cfg.trainer.minibatch_size).register(trainer)
    UpdateWeights(collector, update_weights_interval=1).register(trainer)
    # The project's hooks: train/score/* before the optimisation of each batch, disc/* after it.
    score_hook = ScoreHook()
    score_hook.register(trainer)
    disc_hook = DiscriminatorAccuracyHook()
    disc_hook.register(trainer)

    trainer.train()
    print(f"trained on {trainer.collected_frames} frames in {time.perf_counter() - start:.1f} s")

    # --- 4. evaluation and what the hooks saw ---------------------------------------------------
    eval_env = make_env(env_name, cfg.seed + 1000)
    returns = {
        "policy": evaluate(eval_env, actor, cfg.eval.episodes, max_steps),
        "random": evaluate(eval_env, None, cfg.eval.episodes, max_steps),
        **{source: dataset.episode_returns for source, dataset in datasets.items()},
    }
    results = {
        "env": env_name,
        "seed": cfg.seed,
        "frames": trainer.collected_frames,
        "logs": str(run_dir(logger)),
        # How often each hook ran: once per collected batch.
        "hooks": {"score_hook": score_hook.state_dict(), "disc_hook": disc_hook.state_dict()},
        **{
            name: {"mean_return": statistics.fmean(values), "returns": values}
            for name, values in returns.items()
        },
    }
    for name, values in returns.items():
        print(f"{name:>12}: mean return {statistics.fmean(values):8.1f}")
    (out / "results.json").write_text(json.dumps(results, indent=2))
    close_logger(logger)
    print(f"done in {time.perf_counter() - start:.1f} s; results in {out / 'results.json'}")


if __name__ == "__main__":
    main()
