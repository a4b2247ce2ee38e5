# Trains on 2 CPU cores. What differs from the paper, and why:
# - the DQN teacher sees the compact state that hybrid_torchrl.envs.atari.frames reads off the
#   frames (farmer, gopher, the depth of every hole, the same seen from the farmer, the last
#   action: 121 numbers) through an MLP, as the Apple game's cpu teacher sees its compact state:
#   a Nature-CNN update costs tens of milliseconds of a CPU core, too many for a frame teacher
#   to learn within the budget;
# - for that teacher: Double DQN, a dueling head and 3-step targets (parts of Rainbow), the Huber
#   loss, and a lost carrot is terminal while it trains (DeepMind's DQN training conventions);
#   recording and evaluation play whole games;
# - the teacher learns on the game's rewards divided by 20, not clipped to +-1: a filled hole
#   (20 points) is 1 and a bonked gopher (100) is 5, so the teacher values them as the score
#   does; its Q-values are the score in units of a filled hole, and the students soften them
#   with the paper's T = 0.1, which assumed Q-values in the score's own units (20 times these);
# - the teacher trains on 3M frames (the paper: 10M), not fewer: its greedy validation score
#   was still rising steeply at 1M;
# - the teacher collects in one worker process while it updates on the last batch (torchrl's
#   MultiAsyncCollector): the env and the learner share the 2 cores instead of taking turns;
# - every 200k frames the greedy teacher plays 16 validation games (seeds apart from the
#   evaluation's) and the best network is kept, because DQN's greedy score swings from one
#   stretch of training to the next;
# - the students see 4 stacked 84x84 frames, as in the paper, through the smaller torso of the
#   first DQN paper (Mnih et al., 2013), and train 3 epochs on the paper's 50,000 / 5,000 split;
# - one torch thread: on a 2-core machine two threads fight the ale-py threads;
# - ale-py's worker threads are pinned to the cores (env.game.thread_affinity_offset: 0): between
#   two steps the collector and the policy run Python, and an unpinned worker woken after that
#   gap can land on the busy core (benchmarks/bench_gopher_env.py's pinned row);
# - evaluation plays 30 episodes per agent, each cut at 4,500 steps (5 minutes of play).
defaults:
  - base
  - _self_
threads: 1
collector:
  backend: multiprocess
  num_workers: 1
  sync: false
env:
  game:
    max_episode_steps: 4500
    compact_state: true
    thread_affinity_offset: 0
  teacher_game:
    terminal_on_life_loss: true
dqn:
  total_frames: 3000000
  batch_size: 128
  update_every: 16
  buffer_size: 1000000
  learning_starts: 10000
  eps_end: 0.02
  eps_frames: 250000
  target_update_interval: 2500
  num_envs: 16
  frames_per_batch: 1024
  hidden: [256, 256]
  obs_key: state
  loss_function: smooth_l1
  reward_clip: 0.0
  reward_scale: 0.05
  double_dqn: true
  dueling: true
  n_steps: 3
  checkpoint_every: 100000
  eval_every: 200000
  eval_episodes: 16
student:
  epochs: 3
  lr: 2.5e-4
  cnn: nips
  hidden: [256]
evaluation:
  episodes: 30
# Why each value departs from the paper (the report's deviations table shows them):
paper_departures:
  dqn.total_frames: "cpu budget: 3M frames of the compact-state MLP teacher, with the updates on plain tensors and the async collector; at 1M frames its greedy score was still rising"
  dqn.batch_size: "cpu budget: fewer, larger updates (128 transitions per 16 frames samples each transition 8 times, as Table I's 32 per 4 frames does)"
  dqn.update_every: "128 transitions per 16 frames: Table I's replay ratio (32 per 4 frames) in fewer, larger updates"
  dqn.loss_function: "DeepMind's DQN training convention (Huber loss) for the compact-state teacher"
  dqn.reward_clip: "off: the rewards are scaled instead (dqn.reward_scale); clipped to +-1, a filled hole (20 points) and a bonked gopher (100) are worth the same"
  dqn.reward_scale: "1/20: Gopher's smallest reward (a filled hole, 20 points) is 1 and a bonked gopher (100) 5, the game's own ratio, where clipping makes them equal; the Q-values are the score in units of a filled hole (the paper's T = 0.1 assumes the score's own units: 20 times these)"
  dqn.eps_end: "cpu budget: scaled with the shorter training"
  dqn.eps_frames: "cpu budget: annealed over the first 250k of the 3M frames of training, then 2% exploration"
  dqn.obs_key: "cpu budget: a Nature-CNN update costs tens of ms of a CPU core; the teacher sees the 121-number compact state read off the frames"
  dqn.double_dqn: "Double DQN (van Hasselt et al., 2016) for the compact-state teacher"
  dqn.dueling: "a dueling head (Wang et al., 2016), one of Rainbow's parts (Hessel et al., 2018), for the compact-state teacher"
  dqn.n_steps: "3-step targets, Rainbow's (Hessel et al., 2018): a filled hole's reward reaches the steps that walked to it sooner"
  dqn.target_update_interval: "DeepMind's 10,000 updates of 4 frames: 40,000 frames, here 2,500 updates of 16"
  dqn.hidden: "an MLP over the compact state (no CNN)"
  dqn.num_envs: "16 games at once: ale-py's vector env steps them in one call, halving the Python cost per frame of 8"
  dqn.eval_every: "DQN's greedy score swings from one stretch of training to the next: the best of the validation games is kept"
  student.lr: "cpu budget: 3 epochs instead of 20"
  student.epochs: "cpu budget: 3 epochs over the paper's 50,000 / 5,000 split"
  student.hidden: "the smaller torso of the first DQN paper (Mnih et al., 2013)"
  student.cnn: "the smaller torso of the first DQN paper (Mnih et al., 2013): a Nature-CNN epoch is too slow for 2 cores"
  evaluation.episodes: "cpu budget: 30 games per agent, each cut at 4,500 steps"
