# Atari 2600 Gopher (paper IV-B, Table I's Gopher column) through ale-py's vector env.
# Any value can be overridden on the command line: hybrid-torchrl reproduce gopher dqn.lr=3e-4
env:
  name: gopher
  frame_size: 84          # ale-py resizes to 84x84 grayscale (fixed by the env)
  frame_stack: 4
  frame_padding: same  # ale-py stacks the frames (zeros is the Apple game only)
  game:                   # make_gopher_env options
    noop_max: 30
    sticky_actions: 0.0
    max_episode_steps: 27000
seed: 0
device: auto
threads: 0
parallel_stages: 1      # chain stages at once, each in its own process, where their inputs allow
needs_gpu: false
logger:
  backend: csv
data:
  human_frames: 55000     # paper: 55,000 frames per expert
  rl_expert_frames: 55000
  record_envs: 8
collector:                # how the trainers collect: single | multiprocess | ray
  backend: single
  num_workers: 1
  sync: true
dqn:
  total_frames: 10010000
  lr: 1.0e-4
  batch_size: 32
  update_every: 4
  buffer_size: 1000000
  learning_starts: 10000
  gamma: 0.99
  eps_start: 1.0
  eps_end: 0.01
  eps_frames: 10000000
  target_update_interval: 10000
  num_envs: 8
  frames_per_batch: 256
  hidden: [512]
  obs_key: observation
  loss_function: l2
  n_steps: 1             # Algorithm 1's one-step targets (torchrl's MultiStepTransform for more)
  dueling: false          # one Q output per action (true: a dueling network's two streams)
  reward_clip: 1.0        # DeepMind's DQN: the learner sees rewards clipped to [-1, 1]
  reward_scale: 1.0       # the learner's rewards times this (not with reward_clip: set one)
  checkpoint_every: 100000
student:
  alpha: 0.8              # paper IV-B
  temperature: 0.1
  lr: 1.0e-4
  dropout: 0.5
  batch_size: 32
  epochs: 20
  train_size: 50000
  test_size: 5000
  hidden: [512]
  head: joint          # joint: one softmax over the stack (the paper's) | factored: FactoredPolicyNet
  obs_key: observation
evaluation:
  episodes: 400
  num_envs: 16
  clip_episodes: 2
  # The students act as the policies they were trained to be, an action drawn from their
  # softmax: the human proxy taps FIRE in a small share of its steps, between runs left and
  # right, so FIRE is never a state's most likely action and a greedy student never fires.
  student_actions: sample
judge:                  # the secondary judge (human(-proxy) vs RL teacher); its window is the C2ST's
  window: 16            # 1.6 s of the Apple game, about 1 s of Gopher
  epochs: 20
c2st:                   # the per-agent two-sample test of human-likeness
  holdout: 0.3          # share of the human episodes held out as the human row
  folds: 5
  permutations: 99
  bootstrap: 200        # resamples of the interval, each a whole cross-validation
  max_windows_per_episode: 64
  control_episodes: 20  # episodes of each control agent (random, rest)
resources:              # what a seed asks of a Ray cluster (--seeds ... --backend ray)
  cpus: 1
  gpus: 0
# Why each value departs from the paper (the report's deviations table shows them):
paper_departures:
  evaluation.student_actions: "the human proxy taps FIRE in a small share of its steps, so FIRE is never a state's most likely action and a greedy student never fires"
