# The paper's scale: DDPG for 1e7 steps (Table III), GAIL and the hybrid for 5e6 steps each,
# 220 human(-proxy) and 220 RL-expert episodes of 60 s, one simulator tick per step.
# The networks are small, so a GPU barely helps: the simulator is the bottleneck, and about
# 2e7 env steps of one TORCS take days of wall time.
defaults:
  - base
  - _self_
compute_note: "paper scale: about 2e7 TORCS steps (DDPG 1e7, GAIL and hybrid 5e6 each); days of wall time on a few CPU cores, a GPU does not shorten it much (small networks, the simulator is the bottleneck)"
gail:
  policy_update: trpo   # Algorithm 3, step 6: a TRPO step (the authors ran Baselines' TRPO-GAIL)
