# Trains here on 2 CPU cores. What differs from the paper, and why:
# - the DQN teacher trains for 250k agent steps (1M frames) instead of 10M frames: one update
#   of batch 32 per 16 agent steps, epsilon annealed over 100k steps. The learner sets the pace:
#   one update of the Nature CNN cost 60 to 100 ms of one core here (measured under load), so
#   its 15.6k updates need 15 to 25 core-minutes. Measured on 2026-12-14: 2375 s wall beside
#   other jobs, and the greedy teacher then scored 358.7 +- 103 per episode (31 episodes)
#   against 296.9 +- 194.5 for random play (32 episodes, same cap): barely above random, so this
#   budget is too small for Gopher's DQN;
# - one torch thread: on this shared 2-core machine two threads fight the ale-py threads;
# - students keep the paper's 50,000 / 5,000 split but train 3 epochs;
# - evaluation plays 30 episodes per agent, each cut at 4,500 steps (5 minutes of play).
defaults:
  - base
  - _self_
threads: 1
env:
  game:
    max_episode_steps: 4500
dqn:
  total_frames: 250000
  lr: 2.5e-4
  batch_size: 32
  update_every: 16
  buffer_size: 100000
  learning_starts: 10000
  eps_end: 0.05
  eps_frames: 100000
  target_update_interval: 1000
  num_envs: 8
  frames_per_batch: 512
  checkpoint_every: 25000
student:
  epochs: 3
  lr: 2.5e-4
evaluation:
  episodes: 30
