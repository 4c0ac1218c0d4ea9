# rl-zoo3 hyperparameters of the Atari 100k agents: dqn_alix (DER with A-LIX after the final encoder
# ReLU, preset 'atari') and der (the same agent without a regulariser); zoo_configs/<key>.yml are links
# to this file, train.py loads the one of --algo.
#
# An entry states only what differs from the agent's constructor defaults, which are the paper's
# settings (appendix D, table 7): every effective value is listed in docs/algorithm.md. Budgets count
# AGENT STEPS: 1 agent step = 4 frames (action repeat 4). The env (atari100k-<game>) applies table 7's
# preprocessing; train.py evaluates on whole games with unclipped scores (sb3_alix.envs.atari.EVAL_KWARGS).

default: &atari100k
  policy: CnnPolicy
  n_timesteps: 100000  # 400k frames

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
