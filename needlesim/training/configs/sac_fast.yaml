# SAC, the default of `python -m training.sac` (issue 23's main job): the paper's networks, buffer,
# batch, gamma and tau (sac.yaml, FNPG-NH III-B1), with the run settings that make it learn
# about 4x faster per step (measured: docs/training.md, "The main job learns faster (session 6)").
#
#   python -m training.sac                  # this file
#   python -m training.sac --config paper   # sac.yaml: the paper's hyperparameters exactly
#
# Every key that differs from sac.yaml, and why:
#
# - learning_rate 1e-3 (paper 3e-4) and ent_coef auto_0.1 (SB3's "auto" starts the entropy
#   temperature at 1.0): with the paper's values the temperature needs ~20k updates to fall and the
#   training success was 56-60 % after 120k steps; with these 63-68 % after 30k steps (seed 0).
# - vector_env + start_pool 64 (needlesim keys, not RL Zoo's): the numpy VectorNeedleEnv with 64
#   reachable starts per training scene drawn once per run, so a reset costs no solvability-oracle
#   call (docs/training.md, PPO's "start pool"); the held-out evaluation still draws fresh starts.
# - n_timesteps 100000 (paper route 120000): 25,000 gradient steps.
#
# Not RL-Zoo compatible (vector_env, start_pool); sac.yaml is.
needlesim/NeedleSteering-v0:
  # --- paper hyperparameters (as sac.yaml) ---
  policy: MlpPolicy
  buffer_size: 1000000
  batch_size: 256
  gamma: 0.99
  tau: 0.005
  policy_kwargs: "dict(net_arch=[256, 256], activation_fn=nn.ReLU)"
  # --- run settings (not in the paper; see above) ---
  learning_rate: 1.0e-3
  ent_coef: auto_0.1
  train_freq: 1
  gradient_steps: 1  # one update per round of n_envs (4) transitions, as sac.yaml
  n_timesteps: 100000
  n_envs: 4
  vector_env: true
  start_pool: 64
  # VecNormalize of the rewards only (the paper's rewards reach 1e4); the env scales its observations.
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  env_kwargs:  # gym.make keywords (EnvConfig fields)
    observation: goal  # + target in the tip frame and its distance (11-D)
    action_mode: increment  # the action is the roll of the needle (bicycle-model input)
    start_side: tumor  # paper's future-work (1): starts on the tumor's side
    start_filter: reachable  # only starts from which the target is reachable (docs/environment.md)
