# Apple game (paper IV-A, Table I). Profiles override what differs; any value can be
# overridden on the command line: hybrid-torchrl reproduce apple dqn.lr=1e-4 student.epochs=5
env:
  name: apple
  frame_size: 84
  frame_stack: 4
  frame_padding: same  # what fills the stack at an episode start: same (copies of the first frame) | zeros
  game: {}            # AppleGameConfig fields, e.g. {width: 9, height: 8, apple_lifetime: 30}
seed: 0
device: auto          # auto | cpu | cuda
threads: 0            # torch CPU threads; 0 = torch default
parallel_stages: 1      # chain stages at once, each in its own process, where their inputs allow
needs_gpu: false
logger:
  backend: csv        # csv | tensorboard | wandb
data:
  human_frames: 16000      # paper: 16,000 frames per expert
  rl_expert_frames: 16000
  record_envs: 16
collector:                # how the trainers collect: single | multiprocess | ray
  backend: single
  num_workers: 1
  sync: true
dqn:
  total_frames: 8000000
  lr: 1.0e-6
  batch_size: 32
  update_every: 4
  buffer_size: 200000
  learning_starts: 400000
  gamma: 0.9
  eps_start: 1.0
  eps_end: 0.1
  eps_frames: 4000000
  target_update_interval: 10000
  num_envs: 8
  frames_per_batch: 256
  hidden: [512]
  obs_key: observation
  loss_function: l2
  n_steps: 1             # Algorithm 1's one-step targets (torchrl's MultiStepTransform for more)
  dueling: false          # one Q output per action (true: a dueling network's two streams)
  checkpoint_every: 50000
student:
  alpha: 0.93
  temperature: 0.1
  lr: 1.0e-4
  dropout: 0.5
  batch_size: 32
  epochs: 20
  train_size: 14500
  test_size: 1500
  hidden: [512]
  head: joint          # joint: one softmax over the stack (the paper's) | factored: FactoredPolicyNet
  obs_key: observation
evaluation:
  episodes: 400
  num_envs: 100
  clip_episodes: 2      # episodes per agent kept with their states, for blind-test clips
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
