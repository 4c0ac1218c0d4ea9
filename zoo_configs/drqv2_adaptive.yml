# DrQV2Adaptive: random shifts of the image whose radius (<= 4 px) is tuned by the A-LIX dual
# objective on the ND of the final feature gradient. A-LIX preset: 'released' (target 0.535, lr, betas).
#
# DrQ-v2 / paper appendix D table 6 settings in SB3 units: budgets and schedules are AGENT STEPS
# (1 agent step = 2 frames at action repeat 2); the paper's frames are in the comments.
# Evaluation (train.py defaults): every 5000 agent steps = 10k frames, 10 episodes.

default: &medium  # DMC medium
  n_timesteps: 1500000        # 3M frames
  policy: CnnPolicy
  learning_rate: 1.0e-4
  buffer_size: 1000000
  learning_starts: 2000       # 4000 seed frames of uniform random actions
  batch_size: 256
  tau: 0.01
  gamma: 0.99
  train_freq: 2               # one update every 2 agent steps
  gradient_steps: 1
  n_steps: 3
  obs_frame_stack: 3
  std_schedule: linear(1.0,0.1,500000)
  std_clip: 0.3
  policy_kwargs: "dict(features_dim=50, hidden_dim=1024, encoder_kwargs=dict(preset='released', shift_pad=4))"

# medium tasks (paper: 3M frames)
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
  n_steps: 1
  batch_size: 512

# hard tasks (paper: 30M frames)
dmc-humanoid-walk: &hard
  <<: *medium
  n_timesteps: 15000000       # 30M frames
  learning_rate: 8.0e-5
  std_schedule: linear(1.0,0.1,2000000)
  policy_kwargs: "dict(features_dim=100, hidden_dim=1024, encoder_kwargs=dict(preset='released', shift_pad=4))"
dmc-humanoid-stand: *hard
dmc-humanoid-run: *hard

# easy tasks (not in the paper; DrQ-v2's easy settings: 1M frames, std over 100k steps)
dmc-cartpole-balance: &easy
  <<: *medium
  n_timesteps: 500000         # 1M frames
  std_schedule: linear(1.0,0.1,100000)
dmc-cartpole-balance-sparse: *easy
dmc-cartpole-swingup: *easy
dmc-ball-in-cup-catch: *easy  # the paper's cup_catch
dmc-finger-spin: *easy
dmc-hopper-stand: *easy
dmc-pendulum-swingup: *easy
dmc-walker-stand: *easy
dmc-walker-walk: *easy
