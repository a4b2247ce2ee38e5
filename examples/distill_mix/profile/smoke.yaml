# @package _global_
# CI size: a short teacher, a few episodes per dataset, a short student.
env:
  max_episode_steps: 200
teacher:
  total_frames: 5_000
  init_random_frames: 500
  annealing_frames: 2_500
  updates_per_batch: 5
data:
  episodes: 5
student:
  steps: 500
eval:
  episodes: 5
