# The whole chain at toy size, about a minute: for tests, not for results.
defaults:
  - cpu
  - _self_
data:
  human_frames: 1600
  rl_expert_frames: 1600
dqn:
  total_frames: 6000
  learning_starts: 1000
  eps_frames: 4000
  checkpoint_every: 2000
  buffer_size: 10000
student:
  epochs: 2
  train_size: 1400
  test_size: 200
evaluation:
  episodes: 20
  num_envs: 20
  clip_episodes: 1
c2st:
  permutations: 19    # p-values down to 0.05: enough to exercise the test, at a fifth of its cost
  bootstrap: 50
paper_departures:
  dqn.total_frames: "smoke: toy size, for tests only"
  dqn.buffer_size: "smoke: toy size, for tests only"
  dqn.learning_starts: "smoke: toy size, for tests only"
  dqn.eps_frames: "smoke: toy size, for tests only"
  data.human_frames: "smoke: toy size, for tests only"
  data.rl_expert_frames: "smoke: toy size, for tests only"
  student.train_size: "smoke: toy size, for tests only"
  student.test_size: "smoke: toy size, for tests only"
  student.epochs: "smoke: toy size, for tests only"
  evaluation.episodes: "smoke: toy size, for tests only"
