# @package _global_
# CI size: a few episodes per dataset and five collected batches.
experts_episodes: 3
collector:
  frames_per_batch: 1_000
  total_frames: 5_000
ppo:
  epochs: 2
eval:
  episodes: 2
