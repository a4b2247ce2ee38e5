# The whole Gopher chain at toy size, for tests: not for results.
defaults:
  - cpu
  - _self_
threads: 1
# The tests check that the smoke chain repeats to the digit: only the single-process collector
# does (the cpu profile's async worker hands over batches as the OS schedules it).
collector:
  backend: single
  sync: true
env:
  game:
    max_episode_steps: 300
data:
  human_frames: 1200
  rl_expert_frames: 1200
  record_envs: 4
dqn:
  total_frames: 2048
  learning_starts: 512
  eps_frames: 1024
  buffer_size: 4096
  batch_size: 32
  num_envs: 4
  frames_per_batch: 256
  hidden: [64]
  checkpoint_every: 1024
  eval_every: 1024
  eval_episodes: 2
student:
  epochs: 1
  train_size: 1000
  test_size: 200
  hidden: [64]
evaluation:
  episodes: 8
  num_envs: 4
  clip_episodes: 1
  footage_seconds: 6    # 90 steps: a footage episode of the screen env costs tens of ms a step
c2st:
  permutations: 19    # p-values down to 0.05: enough to exercise the test, at a fifth of its cost
  bootstrap: 50
  control_episodes: 8   # as many as each agent plays
paper_departures:
  dqn.total_frames: "smoke: toy size, for tests only"
  dqn.batch_size: "smoke: toy size, for tests only"
  dqn.buffer_size: "smoke: toy size, for tests only"
  dqn.learning_starts: "smoke: toy size, for tests only"
  dqn.eps_frames: "smoke: toy size, for tests only"
  dqn.num_envs: "smoke: toy size, for tests only"
  dqn.hidden: "smoke: toy size, for tests only"
  dqn.eval_every: "smoke: toy size, for tests only"
  data.human_frames: "smoke: toy size, for tests only"
  data.rl_expert_frames: "smoke: toy size, for tests only"
  student.train_size: "smoke: toy size, for tests only"
  student.test_size: "smoke: toy size, for tests only"
  student.epochs: "smoke: toy size, for tests only"
  student.hidden: "smoke: toy size, for tests only"
  evaluation.episodes: "smoke: toy size, for tests only"
