# DQNALIX: DER (Rainbow) with A-LIX after the final encoder ReLU (preset 'atari': S0 1.0 px,
# ND target 0.75, S Adam lr 1e-4, betas (0.5, 0.999)).
# Paper appendix D table 7 settings in SB3 units: budgets are AGENT STEPS (1 agent step = 4 frames).
# Env (atari100k-<game>): 84x84 grayscale, frame stack 4, action repeat 4 with max-pool, 30 no-ops,
# rewards clipped to [-1, 1] for training, 108k-frame episode cap; evaluate with
#   env_kwargs: dict(clip_rewards=False, terminal_on_life_loss=False)  (sb3_alix.envs.atari.EVAL_KWARGS).
# Evaluation (train.py defaults) counts agent steps too.

default: &atari100k
  n_timesteps: 100000          # 100k agent steps = 400k frames (action repeat 4)
  policy: CnnPolicy
  learning_rate: 1.0e-4
  adam_eps: 1.5e-4             # DER's value; table 7 prints 0.000015
  buffer_size: 100000
  learning_starts: 1600        # random exploration steps
  batch_size: 32
  gamma: 0.99
  train_freq: 1
  gradient_steps: 2            # critic UTD ratio 2
  target_update_interval: 1    # updates
  n_steps: 3
  obs_frame_stack: 4
  max_grad_norm: 10
  double_q: true
  dueling: true
  noisy: true
  distributional: true
  prioritized_replay: true
  per_alpha: 0.5
  per_beta0: 0.4
  policy_kwargs: "dict(features_dim=50, hidden_dim=256, sigma0=0.1, encoder_kwargs=dict(regularizer='alix', preset='atari'))"

# the 26 games of the paper's Atari 100k table
atari100k-alien: *atari100k
atari100k-amidar: *atari100k
atari100k-assault: *atari100k
atari100k-asterix: *atari100k
atari100k-bank-heist: *atari100k
atari100k-battle-zone: *atari100k
atari100k-boxing: *atari100k
atari100k-breakout: *atari100k
atari100k-chopper-command: *atari100k
atari100k-crazy-climber: *atari100k
atari100k-demon-attack: *atari100k
atari100k-freeway: *atari100k
atari100k-frostbite: *atari100k
atari100k-gopher: *atari100k
atari100k-hero: *atari100k
atari100k-jamesbond: *atari100k
atari100k-kangaroo: *atari100k
atari100k-krull: *atari100k
atari100k-kung-fu-master: *atari100k
atari100k-ms-pacman: *atari100k
atari100k-pong: *atari100k
atari100k-private-eye: *atari100k
atari100k-qbert: *atari100k
atari100k-road-runner: *atari100k
atari100k-seaquest: *atari100k
atari100k-up-n-down: *atari100k
