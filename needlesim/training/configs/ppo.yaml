# Proximal Policy Optimization, FNPG-NH section III-B1.
#
# RL Zoo format: runs unchanged under
#   python -m rl_zoo3.train --algo ppo --env needlesim/NeedleSteering-v0 -conf training/configs/ppo.yaml --gym-packages needlesim
# (docs/training.md). Every key is a Zoo key; the needlesim-only settings are gym.make keywords in
# env_kwargs. python -m training.ppo reads the same file (and adds --her, --scenes, ...).
#
# Paper: "actor and critic both have two fully connected layers of size [64,64]. ReLU activation is
# used in the first layer of both ... Tanh is used as the activation for the second layer of the
# actor and a linear activation is used for the critic. Mini-batch 64, learning rate 3e-4,
# gamma 0.99, GAE lambda 0.95, clip range 0.2."
#
# SB3's MlpPolicy applies ONE activation to every hidden layer, so "ReLU then Tanh" (actor) and
# "ReLU then linear" (critic) cannot be written with it. We use the small custom policy
# needlesim.networks.PaperActorCriticPolicy ("PaperMlpPolicy"), whose separate actor and critic
# MLPs take one activation per hidden layer: actor 64-ReLU-64-Tanh, critic 64-ReLU-64-linear.
# The Gaussian mean and the value head after them are linear, as in every SB3 PPO policy; actions
# are clipped to the action bounds. Values the paper does not state keep the SB3 defaults
# (n_steps 2048 per env, n_epochs 10, ent_coef 0, vf_coef 0.5, max_grad_norm 0.5).
needlesim/NeedleSteering-v0:
  # --- paper hyperparameters (asserted by tests/test_training_config.py) ---
  policy: needlesim.networks.PaperMlpPolicy  # a dotted class path, as the Zoo imports it
  learning_rate: 3.0e-4
  batch_size: 64
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  policy_kwargs:
    net_arch:
      pi: [64, 64]
      vf: [64, 64]
    pi_activations: [relu, tanh]
    vf_activations: [relu, linear]
  # --- run settings (not in the paper) ---
  n_timesteps: 600000
  n_envs: 4
  # VecNormalize of the rewards only (the paper's rewards reach 1e4); the env scales its observations.
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  env_kwargs:  # gym.make keywords (EnvConfig fields)
    observation: goal  # + target in the tip frame and its distance (11-D)
    action_mode: increment  # the action is the roll of the needle (bicycle-model input)
