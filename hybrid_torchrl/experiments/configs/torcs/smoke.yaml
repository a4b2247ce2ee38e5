# The whole chain at toy size, about a minute or two: for tests, not for results. Episodes of 4 s,
# so no lap is expected (a lap of g-track-1 is 2 km).
defaults:
  - cpu
  - _self_
env:
  max_episode_seconds: 4.0
data:
  human_episodes: 4
  rl_expert_episodes: 3
ddpg:
  total_frames: 600
  epoch_cycles: 2
  train_steps: 20
  batch_size: 32
  warmup_frames: 200
  noise_annealing_frames: 600
  eval_every: 300
gail:
  total_frames: 400
  frames_per_batch: 100
  minibatch_size: 50
  ppo_epochs: 2
  vf_minibatch_size: 50   # TRPO's value minibatches within the 100-frame batch
  g_step: 1
  checkpoint_every: 200
evaluation:
  episodes: 2
  max_episode_seconds: 6.0
judge:
  window: 8
  epochs: 5
c2st:
  permutations: 19    # p-values down to 0.05: enough to exercise the test, at a fifth of its cost
  bootstrap: 50
paper_departures:
  ddpg.total_frames: "smoke: toy size, for tests only"
  ddpg.epoch_cycles: "smoke: toy size, for tests only"
  ddpg.train_steps: "smoke: toy size, for tests only"
  ddpg.batch_size: "smoke: toy size, for tests only"
  env.max_episode_seconds: "smoke: toy size, for tests only"
  env.training_episode_seconds: "smoke: toy size, for tests only"
  data.human_episodes: "smoke: toy size, for tests only"
  gail.total_frames: "smoke: toy size, for tests only"
  gail.frames_per_batch: "smoke: toy size, for tests only"
