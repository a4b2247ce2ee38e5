# Sized for a few CPU cores (the report's timings say how long each stage took).
# What differs from the paper, and why:
# - one agent step is 5 simulator ticks (0.1 s): 5x fewer decisions per lap and a 5x shorter
#   credit-assignment horizon for DDPG (the proxy then reacts after 1 step = 0.1 s);
# - DDPG: Baselines-style 64x64 nets become 128x128 with the usual gym_torcs DDPG rates
#   (actor 1e-4, critic 1e-3; Table III's pair reads the other way round), noise annealed;
# - DDPG for 3e5 steps instead of 1e7, with 5-step critic targets (D4PG's); GAIL / hybrid for
#   6e5 steps each instead of 5e6, so that the chain fits in the 75 minutes of issue 16, with a
#   discriminator step after every batch (see gail:).
# The demonstrations are the paper's 220 + 220 episodes (base.yaml): recording them takes 2-4
# minutes per source, and every episode parks the cars elsewhere, so the discriminator sees each
# expert pass 220 placements of them instead of 40.
defaults:
  - base
  - _self_
threads: 1   # small networks on a busy machine: one thread beats contending ones
# GAIL on the proxy's data trains beside the DDPG teacher, the hybrid after it: each trainer and
# its TORCS use about one core between them (they take turns), so two stages fill the 2 cores.
parallel_stages: 2
env:
  action_repeat: 5
human_proxy:
  reaction_steps: 1
ddpg:
  total_frames: 300000
  epoch_cycles: 10
  train_steps: 50
  actor_lr: 1.0e-4
  critic_lr: 1.0e-3
  batch_size: 128
  buffer_size: 300000
  # 5-step critic targets (D4PG, Barth-Maron et al., 2018): the future a crash loses reaches
  # the steps half a second before it in one update instead of five.
  n_steps: 5
  warmup_frames: 2000
  noise_sigma_end: 0.05
  noise_annealing_frames: 100000
  actor_hidden: [128, 128]
  critic_hidden: [128, 128]
  # DDPG's actor can collapse late in training: every 20k frames the greedy actor drives three
  # validation races, each with its own placement of the parked cars (one race would pick the
  # actor that happens to pass one placement), and the best mean is the teacher.
  eval_every: 20000
  eval_episodes: 3
gail:
  # The 75-minute budget: one after another the chain took 36 min on a quiet day (2026-12-24; each
  # student 10-14 min) and its stages twice as long on a busy one (teacher 23 min, GAIL 21 min);
  # with parallel_stages 2 it took 22 min on the quiet day.
  # The students' training races were still lengthening at 3e5 on seeds 0-2; twice this (1.2e6,
  # seeds 0 and 1, docs/results.md) did not drive the hybrid further in evaluation.
  total_frames: 600000
  frames_per_batch: 1000
  minibatch_size: 100
  # Baselines' schedule (3 batches per discriminator step of one minibatch) gives its 5e6-frame
  # run about 1,630 discriminator Adam steps, but 6e5 frames only 200: with so few, D stays near
  # 0.5 everywhere, the reward -log(1 - D) is about log 2 at every step, a constant bonus for
  # staying alive, and the policy learns to crawl. One batch per discriminator step, split into
  # 10 minibatches, gives 6,000 steps.
  g_step: 1
  d_step: 10
  # The policy step is the paper's TRPO (base.yaml); docs/results.md compares it with PPO
  # (gail.policy_update=ppo) at this size.
  checkpoint_every: 10000
evaluation:
  # Every agent's races are bimodal: it fails at the parked cars within the first 350 m or drives
  # on for a lap or more, so one race moves a 10-race mean by a tenth of that gap (seed 0's hybrid:
  # 1,415 +- 1,396 m over 10). 30 races take about 1.5 min for all agents.
  episodes: 30
judge:
  window: 20   # 2 s at 10 steps per second
# Why each value departs from the paper (the report's deviations table shows them):
paper_departures:
  ddpg.total_frames: "cpu budget: 3e5 steps so that the chain fits in 75 minutes; at 2e5 the seed-0 teacher's training races were still lengthening (5-step targets)"
  ddpg.n_steps: "5-step critic targets (D4PG, Barth-Maron et al., 2018): a crash's lost future reaches the steps half a second before it in one update"
  ddpg.critic_lr: "the usual gym_torcs DDPG rates (Table III's pair reads the other way round)"
  ddpg.actor_lr: "the usual gym_torcs DDPG rates (Table III's pair reads the other way round)"
  ddpg.epoch_cycles: "cpu budget: scaled with the shorter training"
  ddpg.buffer_size: "cpu budget: 3e5 steps of training"
  ddpg.batch_size: "with the 128x128 networks"
  env.action_repeat: "5 ticks (0.1 s) per step: 5x fewer decisions per lap and a 5x shorter credit-assignment horizon for DDPG"
  gail.total_frames: "cpu budget: 6e5 steps per student, what the chain's 75 minutes leave them; at 3e5 their training races were still lengthening"
  gail.frames_per_batch: "1,000 steps per batch: 10 discriminator minibatches of 100 policy pairs (gail.d_step)"
  gail.g_step: "cpu budget: a discriminator step after every batch, so that 6e5 frames give more discriminator steps than Baselines' 5e6"
  gail.d_step: "cpu budget: 10 minibatches per step (6,000 in all; Baselines' 5e6-frame run has 1,630); with Baselines' schedule (200 here) the reward stays a constant survival bonus"
