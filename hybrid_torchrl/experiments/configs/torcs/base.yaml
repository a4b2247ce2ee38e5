# TORCS (paper IV-C, Tables III and IV). Profiles override what differs; any value can be
# overridden on the command line: hybrid-torchrl reproduce torcs env.obstacles=5 ddpg.actor_lr=1e-4
env:
  name: torcs
  track: g-track-1      # `hybrid-torchrl torcs tracks` lists the installed ones
  car: car1-trb1
  # Parked cars ahead on the track (0-9): the paper built the experiment around stationary bots
  # "to simulate a situation where the human decision factor would stand out more" (IV-C), and
  # the human proxy drives around them. Each episode parks them elsewhere, drawn from the env's
  # seed, so evaluation episodes are none of the recorded ones and the same for every agent.
  obstacles: 3
  obstacle_spacing: 80.0  # mean metres between consecutive cars
  obstacle_jitter: 0.5    # each gap drawn within 1 +- 0.5 of its mean
  teacher_start_spread: 0.0  # m: DDPG's training races start up to this much further back
  max_episode_seconds: 60.0   # the paper's recordings: 60-s episodes
  training_episode_seconds: null  # the races DDPG, GAIL and the hybrid train on; null: max_episode_seconds
  action_repeat: 1      # simulator ticks (~0.021 s) per agent step
  offtrack_seconds: 0.5 # null: never end an episode for leaving the track
  reverse_seconds: 0.2
  stuck_seconds: 5.0
  stuck_distance: 2.0
seed: 0
device: auto            # auto | cpu | cuda
threads: 0              # torch CPU threads; 0 = torch default
parallel_stages: 1      # chain stages at once, each in its own process, where their inputs allow
needs_gpu: false
compute_note: ""
logger:
  backend: csv          # csv | tensorboard | wandb
human_proxy: {}         # DriverParams changes, e.g. +human_proxy.reaction_steps=3
data:
  # The paper: 220 episodes of 60 s, "totaling 792,000 transitions". At one robot tick per step
  # (about 0.0211 s of simulated time here) 220 x 60 s make about 625,000 transitions; 792,000
  # would need 3,600 steps per episode (1/60 s per step, or 76-s episodes). This config reads
  # the episode count and length as given and records what the simulator's tick makes of them.
  human_episodes: 220
  rl_expert_episodes: 220
  record_envs: 1
  human_test_fraction: 0.1
ddpg:                   # Table III (see DDPGConfig for how "tau 10" and "epochs 100" are read)
  total_frames: 10000000
  epochs: null
  epoch_cycles: 20
  rollout_steps: 100
  train_steps: 50
  critic_lr: 1.0e-4
  actor_lr: 1.0e-3
  buffer_size: 1000000
  gamma: 0.99
  tau: 0.01
  batch_size: 64
  num_envs: 1
  warmup_frames: 0
  noise: ou
  noise_sigma: 0.2
  noise_sigma_end: null
  noise_dt: 0.01        # Baselines' OU time step
  n_steps: 1            # one-step TD targets, as Algorithm 2 (DDPG) and Baselines
  actor_hidden: [64, 64]
  critic_hidden: [64, 64]
  eval_every: 0         # frames between greedy validation episodes; the best actor is the teacher (0: the last)
  eval_episodes: 1
gail:                   # Table IV is empty in our copy of the paper: OpenAI Baselines' GAIL defaults
  total_frames: 5000000
  frames_per_batch: 1024
  num_envs: 1
  g_step: 3
  d_step: 1
  d_lr: 3.0e-4
  d_entropy_coef: 1.0e-3
  adversary_hidden: 100
  adversary_activation: tanh   # Baselines' gail/adversary.py: tanh hidden layers
  policy_hidden: [100, 100]
  gamma: 0.995
  gae_lambda: 0.97
  # running mean/std of the observations in front of the policy, value and discriminator
  # (Baselines' gail/mlp_policy.py ob_rms, gail/adversary.py obs_rms)
  normalize_observations: true
  # Baselines' starting weights: normc policy and value (the action mean's layer at 0.01),
  # Glorot-uniform discriminator, zero biases
  weight_init: baselines
  # Baselines' policy: a plain Gaussian on the raw action, clipped by the env (tanh_normal:
  # a tanh-squashed Gaussian inside the bounds)
  policy_distribution: normal
  policy_update: trpo   # the paper's policy step (Algorithm 3, step 6); ppo: torchrl's ClipPPOLoss
  # PPO (Baselines' ppo1 MuJoCo values)
  ppo_epochs: 10
  minibatch_size: 64
  policy_lr: 3.0e-4
  # TRPO (Baselines' gail/run_mujoco.py and gail/trpo_mpi.py)
  max_kl: 0.01
  cg_iters: 10
  cg_damping: 0.1
  line_search_steps: 10
  kl_tolerance: 1.5     # a line-search step may reach 1.5 max_kl, as in trpo_mpi
  fisher_subsample: 5   # Fisher-vector products on every 5th step of the batch
  vf_iters: 5
  vf_lr: 1.0e-3
  vf_minibatch_size: 128
  checkpoint_every: 50000
hybrid_alpha: 0.5       # the paper's alpha for TORCS; GAIL is alpha = 0
evaluation:
  episodes: 20
  num_envs: 1
  max_episode_seconds: 120.0  # a lap of g-track-1 (2,057 m) fits
  # GAIL and the hybrid drive their policy's deterministic action (the mean clipped to the
  # bounds; tanh(loc) for a tanh-Gaussian), as Baselines' GAIL evaluates (run_mujoco.py,
  # stochastic_policy=False); sample: an action drawn from it
  student_actions: greedy
judge:
  window: 50            # 1 s at one tick per step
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
paper_departures: {}
