# Soft Actor-Critic, FNPG-NH section III-B1.
#
# RL Zoo format: runs unchanged under
#   python -m rl_zoo3.train --algo sac --env needlesim/NeedleSteering-v0 -conf training/configs/sac.yaml --gym-packages needlesim
# (docs/training.md). Every key is a Zoo key; the needlesim-only settings are gym.make keywords in
# env_kwargs. python -m training.sac reads the same file (and adds --her, --scenes, ...).
#
# Paper: "Two fully connected layers of size [256,256] ... ReLU for the first layer ...
# final layer activations are Tanh and linear for the actor and the critic ... replay buffer
# 10^6, mini-batch 256, learning rate 3e-4, gamma 0.99, tau 0.005."
#
# How SB3 expresses it (exact): `activation_fn` is applied to every hidden layer (ReLU); the SAC
# actor's Gaussian is squashed by tanh (the paper's "Tanh" final layer) and both critics end in a
# linear layer. Values the paper does not state keep the SB3 defaults (learning_starts 100,
# train_freq 1, gradient_steps 1, ent_coef "auto").
needlesim/NeedleSteering-v0:
  # --- paper hyperparameters (asserted by tests/test_training_config.py) ---
  policy: MlpPolicy
  learning_rate: 3.0e-4
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"
  # --- run settings (not in the paper; chosen so the default run takes ~10 min on 2 cores) ---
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
    start_side: tumor  # paper's future-work (1): starts on the tumor's side; "either" is the paper's region
    # Only starts from which the target is reachable under the 100 mm turning radius (docs/
    # environment.md): with the paper's draw most episodes cannot be won and 10 minutes of SAC
    # learn 4 % held-out success; with this 68 % (random policy: 6 %). "any" is the paper's draw.
    start_filter: reachable
