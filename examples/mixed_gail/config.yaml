# MixedGAILLoss + ClipPPOLoss on Pendulum-v1. `profile=smoke` (profile/smoke.yaml) is the CI size.
defaults:
  - _self_
  - profile: null

seed: 0
# Small MLPs: one thread is faster than several on a CPU.
num_threads: 1

env:
  name: Pendulum-v1
  max_episode_steps: 200

# The expert datasets, by source: scripted swing-up controllers (pendulum_utils.EnergySwingUp).
# rl_expert is the controller itself, standing in for a trained RL expert; human_proxy is the
# same controller played badly (slow reactions, an unsteady hand), a stand-in for a person.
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
  lr: 3.0e-4
  batch_size: 256
  steps_per_batch: 5
  entropy_coef: 0.0
  use_grad_penalty: false
  # gail: -log(1 - D); log_d: log D; logit: log D - log(1 - D).
  reward_kind: gail

ppo:
  num_cells: [64, 64]
  lr: 3.0e-4
  gamma: 0.99
  lmbda: 0.95
  epochs: 5
  minibatch_size: 250
  clip_epsilon: 0.2
  entropy_coeff: 1.0e-3
  critic_coeff: 0.5
  max_grad_norm: 1.0

eval:
  episodes: 5

logger:
  # csv, tensorboard or wandb (offline unless W&B credentials are configured).
  backend: csv
  exp_name: mixed_gail

hydra:
  run:
    # Under runs/, which git ignores.
    dir: runs/examples/mixed_gail/${now:%Y-%m-%d_%H-%M-%S}
