# @package _global_
# CI size: a few episodes per dataset and five collected batches.
experts_episodes: 3
collector:
  frames_per_batch: 1_000
  total_frames: 5_000
trainer:
  epochs: 2
  optim_steps_per_batch: 4
eval:
  episodes: 2
