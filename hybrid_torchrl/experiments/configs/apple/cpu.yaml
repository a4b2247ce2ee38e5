# Trains here in minutes on 2 CPU cores. What differs from the paper, and why:
# - the DQN teacher sees the compact state vector (an MLP), not frames, with a larger lr and
#   batch and far fewer frames: an MLP on 7 numbers learns the chase in minutes;
# - the students see 5 stacked frames drawn at 20x20 pixels (one pixel per arena cell plus the
#   border) with a small CNN, so that an epoch takes seconds; an episode's first stacks are
#   padded with blank frames;
# - the students' action distribution is factored: rest or move from the whole stack, the
#   move's direction from where things are in the last frame only (student.head,
#   FactoredPolicyNet). The human proxy rests 2-4 ticks after an apple appears: with 4 frames
#   an apple 3 ticks old (the proxy rests half the time) and one 4 ticks old (it moves) look
#   the same; and a student with one softmax over the stack takes its direction from the motion
#   in its frames, so on the first move after a rest it has none to copy and guesses.
#   scripts/apple_il_diagnosis.py shows both.
defaults:
  - base
  - _self_
threads: 1   # small networks: one thread is faster than two contending ones
env:
  frame_size: 20
  frame_stack: 5
  frame_padding: zeros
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
  head: factored
  cnn: nips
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
  env.frame_stack: "the human proxy moves 2-4 ticks after an apple appears: 5 frames tell an apple 3 ticks old from one 4 ticks old, 4 do not"
  env.frame_padding: "with blank frames before an episode's first, a stack shows how long the first apple has been in sight, as it does for every later apple"
  student.head: "the decision to rest or move from the whole stack, a move's direction from where the player and the apple are in the last frame (no motion to copy)"
  student.cnn: "cpu budget: the factored head's timing torso, so that the two heads cost no more than one Nature torso"
