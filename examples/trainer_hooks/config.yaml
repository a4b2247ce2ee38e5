# MixedGAILLoss + ClipPPOLoss in torchrl's Trainer on Pendulum-v1, with the project's hooks.
# `profile=smoke` (profile/smoke.yaml) is the CI size.
defaults:
  - _self_
  - profile: null

seed: 0
# Small MLPs: one thread is faster than several on a CPU.
num_threads: 1

env:
  name: Pendulum-v1
  max_episode_steps: 200

# The expert datasets, by source (pendulum_utils.EnergySwingUp): rl_expert is the scripted
# controller standing in for a trained RL expert, human_proxy the same controller played badly.
experts:
  rl_expert: {hold: 0.0, noise: 0.0}
  human_proxy: {hold: 0.5, noise: 1.0}
experts_episodes: 20

collector:
  frames_per_batch: 2_000
  total_frames: 200_000

gail:
  # Weight of rl_expert in the discriminator's expert mixture; 1 - alpha goes to human_proxy.
  alpha: 0.5
  num_cells: [64, 64]
  # Expert pairs per source in each optimisation step.
  batch_size: 256

ppo:
  num_cells: [64, 64]
  gamma: 0.99
  lmbda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 1.0e-3
  critic_coeff: 0.5

trainer:
  # One Adam over the policy, the critic and the discriminator.
  lr: 3.0e-4
  epochs: 5
  optim_steps_per_batch: 8
  minibatch_size: 250
  max_grad_norm: 1.0
  progress_bar: false

eval:
  episodes: 5

logger:
  # csv, tensorboard or wandb (offline unless W&B credentials are configured).
  backend: csv
  exp_name: trainer_hooks

hydra:
  run:
    # Under runs/, which git ignores.
    dir: runs/examples/trainer_hooks/${now:%Y-%m-%d_%H-%M-%S}
