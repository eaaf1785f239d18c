# Deep Deterministic Policy Gradient, FNPG-NH section III-B1.
#
# RL Zoo format: runs unchanged under
#   python -m rl_zoo3.train --algo ddpg --env needlesim/NeedleSteering-v0 -conf training/configs/ddpg.yaml --gym-packages needlesim
# (docs/training.md). Every key is a Zoo key; the needlesim-only settings are gym.make keywords in
# env_kwargs. python -m training.ddpg reads the same file (and adds --her, --scenes, ...).
#
# Paper: "actor and critic both have two fully connected layers of size [400,300] ... ReLU first
# layer ... final layer Tanh for the actor and linear for the critic ... replay buffer 10^6,
# learning rate 10^-3 for both networks, mini-batch 100, gamma 0.99, tau 0.005 ...
# Ornstein-Uhlenbeck ('Ouzou') noise; target networks cloned from actor and critic."
#
# How SB3 expresses it (exact): ReLU on both hidden layers, the actor's output goes through tanh
# (squash_output), the critic's output is linear, target networks are copies initialised with the
# same weights, one learning rate for both optimisers. The paper gives no OU parameters: we use
# SB3's OrnsteinUhlenbeckActionNoise (theta 0.15, dt 0.01) with sigma = noise_std in the
# normalised [-1, 1] action space.
needlesim/NeedleSteering-v0:
  # --- paper hyperparameters (asserted by tests/test_training_config.py) ---
  policy: MlpPolicy
  learning_rate: 1.0e-3
  buffer_size: 1000000
  batch_size: 100
  gamma: 0.99
  tau: 0.005
  noise_type: ornstein-uhlenbeck
  noise_std: 0.1
  policy_kwargs: "dict(net_arch=[400, 300], activation_fn=nn.ReLU)"
  # --- run settings (not in the paper) ---
  # Update schedule (SB3 defaults, written out: issue 18). train_freq counts vector-env steps,
  # each of which collects n_envs transitions; gradient_steps updates follow each round. With
  # n_envs 4 that is ONE gradient step per 4 transitions (replay ratio 0.25), and the updates,
  # not the env, bound the run: the env steps at ~5,000/s alone, SAC/DDPG learn at ~100-400
  # steps/s here (docs/training.md, "Speed"). gradient_steps: -1 would do one update per
  # transition (4x slower per step, more learning per step).
  train_freq: 1
  gradient_steps: 1
  n_timesteps: 120000
  n_envs: 4
  # VecNormalize of the rewards only (the paper's rewards reach 1e4); the env scales its observations.
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  env_kwargs:  # gym.make keywords (EnvConfig fields)
    observation: goal  # + target in the tip frame and its distance (11-D)
    action_mode: increment  # the action is the roll of the needle (bicycle-model input)
    # Only starts from which the target is reachable (docs/environment.md, docs/training.md);
    # "any" is the paper's draw, where most episodes cannot be won.
    start_filter: reachable
