# Trains here in minutes on 2 CPU cores. What differs from the paper, and why:
# - the DQN teacher sees the compact state vector (an MLP), not frames, with a larger lr and
#   batch and far fewer frames: an MLP on 7 numbers learns the chase in minutes;
# - the students see 4 stacked frames, as in the paper, but drawn at 20x20 pixels (one pixel
#   per arena cell plus the border) with a small CNN, so that an epoch takes seconds.
defaults:
  - base
  - _self_
threads: 1   # small networks: one thread is faster than two contending ones
env:
  frame_size: 20
dqn:
  total_frames: 160000
  lr: 1.0e-3
  batch_size: 128
  update_every: 8
  buffer_size: 100000
  learning_starts: 10000
  eps_frames: 80000
  eps_end: 0.02
  target_update_interval: 500
  num_envs: 16
  frames_per_batch: 512
  hidden: [256, 256]
  obs_key: state
  checkpoint_every: 50000
student:
  batch_size: 64
  epochs: 8
  lr: 5.0e-4
  hidden: [256]
# Why each value departs from the paper (the report's deviations table shows them):
paper_departures:
  dqn.total_frames: "cpu budget: an MLP on the 7-number state learns the chase in minutes"
  dqn.lr: "cpu budget: the MLP teacher takes larger steps than Table I's CNN"
  dqn.batch_size: "cpu budget: fewer, larger updates (update_every 8)"
  dqn.update_every: "cpu budget: fewer, larger updates (batch 128)"
  dqn.buffer_size: "cpu budget: 160k frames of training fit in 100k transitions"
  dqn.learning_starts: "cpu budget: scaled with the 160k frames of training"
  dqn.eps_end: "the greedy chase is deterministic: little exploration is needed at the end"
  dqn.eps_frames: "cpu budget: half of the 160k frames of training"
  dqn.target_update_interval: "cpu budget: scaled with the shorter training"
  dqn.obs_key: "cpu budget: the teacher sees the compact state, not frames"
  dqn.hidden: "an MLP over the compact state (no CNN)"
  env.frame_size: "cpu budget: one pixel per arena cell plus the border, so an epoch takes seconds"
  student.lr: "cpu budget: 8 epochs instead of 20"
  student.batch_size: "cpu budget: 8 epochs instead of 20"
  student.epochs: "cpu budget: the test cross-entropy flattens within 8 epochs"
  student.hidden: "a smaller head over the 20x20 frames"
