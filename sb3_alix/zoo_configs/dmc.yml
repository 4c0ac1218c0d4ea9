# rl-zoo3 hyperparameters of the pixel DMC agents: td3_alix, td3_lix, drqv2, drqv2_adaptive and
# td3_noaug (zoo_configs/<key>.yml are links to this file; train.py loads the one of --algo).
#
# An entry states only what differs from the agent's constructor defaults, which are the paper's
# settings for the medium tasks (appendix D, table 6); the remaining entries are the paper's per-task
# overrides. Every effective value, and where each comes from, is listed in docs/algorithm.md.
# Budgets and schedules are AGENT STEPS: 1 agent step = 2 frames (action repeat 2).
#
# The regulariser is the agent's own (td3_alix: A-LIX with the released code's numbers, preset
# 'released'; td3_lix: LIX with S = 1.25 px; drqv2: random shifts, pad 4; drqv2_adaptive: shifts tuned by
# A-LIX's dual objective; td3_noaug: none). Table 6's A-LIX numbers instead:
#   -params "policy_kwargs:dict(encoder_kwargs=dict(preset='paper'))"
# (-params replaces an entry's whole policy_kwargs: on the hard tasks add features_dim=100.)

default: &medium  # DMC medium tasks (paper: 3M frames)
  policy: CnnPolicy
  n_timesteps: 1500000  # 3M frames

dmc-acrobot-swingup: *medium
dmc-cartpole-swingup-sparse: *medium
dmc-cheetah-run: *medium
dmc-finger-turn-easy: *medium
dmc-finger-turn-hard: *medium
dmc-hopper-hop: *medium
dmc-quadruped-run:
  <<: *medium
  buffer_size: 100000
dmc-quadruped-walk: *medium
dmc-reach-duplo: *medium
dmc-reacher-easy: *medium
dmc-reacher-hard: *medium
dmc-walker-run:
  <<: *medium
  batch_size: 512
  n_steps: 1

# hard tasks (paper: 30M frames)
dmc-humanoid-walk: &hard
  <<: *medium
  n_timesteps: 15000000  # 30M frames
  learning_rate: 8.0e-5
  std_schedule: linear(1.0,0.1,2000000)
  policy_kwargs: {features_dim: 100}
dmc-humanoid-stand: *hard
dmc-humanoid-run: *hard

# easy tasks (not in the paper; DrQ-v2's easy settings: 1M frames, std annealed over 100k steps)
dmc-cartpole-balance: &easy
  <<: *medium
  n_timesteps: 500000  # 1M frames
  std_schedule: linear(1.0,0.1,100000)
dmc-cartpole-balance-sparse: *easy
dmc-cartpole-swingup: *easy
dmc-ball-in-cup-catch: *easy  # the paper's cup_catch
dmc-finger-spin: *easy
dmc-hopper-stand: *easy
dmc-pendulum-swingup: *easy
dmc-walker-stand: *easy
dmc-walker-walk: *easy
