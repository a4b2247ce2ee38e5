# DistillMixLoss on CartPole-v1. `profile=smoke` (profile/smoke.yaml) is the CI size.
defaults:
  - _self_
  - profile: null

seed: 0
# Small MLPs: one thread is faster than several on a CPU.
num_threads: 1

env:
  name: CartPole-v1
  # Recorded and evaluated episodes are cut here (CartPole-v1 itself stops at 500).
  max_episode_steps: 500

teacher:
  num_cells: [64, 64]
  total_frames: 40_000
  init_random_frames: 1_000
  frames_per_batch: 10
  updates_per_batch: 10
  batch_size: 128
  buffer_size: 20_000
  lr: 1.0e-3
  gamma: 0.99
  eps_init: 1.0
  eps_end: 0.05
  annealing_frames: 10_000
  # SoftUpdate keeps this fraction of the target weights at each update.
  target_eps: 0.995

data:
  episodes: 20
  # The scripted human proxy pushes towards sign(angle + lookahead * angular velocity) and
  # presses a random key with probability noise: weaker than the teacher, better than chance.
  proxy_lookahead: 0.5
  proxy_noise: 0.5

student:
  num_cells: [64, 64]
  # Weight of the teacher's distillation term; 1 - alpha goes to cloning the human proxy.
  alpha: 0.7
  temperature: 0.1
  steps: 2_000
  batch_size: 128
  lr: 1.0e-3
  log_every: 100

eval:
  episodes: 10

logger:
  # csv, tensorboard or wandb (offline unless W&B credentials are configured).
  backend: csv
  exp_name: distill_mix

hydra:
  run:
    # Under runs/, which git ignores.
    dir: runs/examples/distill_mix/${now:%Y-%m-%d_%H-%M-%S}
