# PPO on the vectorised needle env (issue 18): the paper's networks and update rule
# (training/configs/ppo.yaml: architecture, gamma, GAE lambda, clip range), with run settings
# changed so that PPO learns this task on the numpy VectorNeedleEnv in minutes:
#
#   python -m training.ppo --config training/configs/ppo_vector.yaml --seed 0 --out runs/ppo_vec_s0
#
# ppo.yaml stays the reproduction default (the paper's learning rate 3e-4, SB3's initial action
# std 1). Every key below that differs from it, and why (measured: docs/training.md, "Why PPO did
# not learn"; 150k-step diagnostic runs, held-out success on the same 100 test starts):
#
# - policy_kwargs.log_std_init -1.5 (SB3 default 0): the Gaussian's initial std is 0.22 instead
#   of 1.0. The action is a roll increment in [-1, 1] (x pi rad). With std 1 a third of the
#   sampled actions fall outside the box and are clipped to +-pi, every step rolls the bevel by
#   a random ~60 degrees, and the needle wanders like a random policy; PPO's std decays only to
#   ~0.9 in 200k steps and held-out success stays at random level (9 % vs 10 %). The paper gives
#   no initial std. With -1 (std 0.37): 48 %; with -1.5: 53 %.
# - learning_rate 1e-3 (paper 3e-4): 59-63 % instead of 48-53 % after 150k steps; the clip range
#   keeps the updates small (approx KL ~0.01).
# - n_envs 64, n_steps 128 (rollout of 8192 steps), batch_size 256 (paper 64), n_epochs 10: 320
#   gradient steps per rollout. The paper's mini-batch 64 would quadruple that; 1024 runs 1.5x
#   faster but learns less per step (38 % vs 48 %).
# - vector_env (needlesim key, not RL Zoo's: the Zoo cannot build this env): one NeedleVecEnv
#   (64 needles per numpy call, exact_fractions off: the same MDP, see needlesim/env/vector.py).
# - start_pool 64 (needlesim key): every episode starts at one of 64 reachable starts per scene,
#   drawn once per run (1,280 starts on the 20 training scenes). Drawing every start afresh costs
#   one solvability-oracle call per new voxel column (~85 ms, ~1,000 columns per scene) and held
#   the vector env at ~480 steps/s with random actions; with the pool it steps at ~9,400/s. The
#   held-out evaluation draws fresh starts on unseen scenes.
# - observation goal (the shipped SAC's): PPO with sensing learned less in the same budget
#   (25 % vs 63 % after 150k steps; ablation in docs/training.md).
needlesim/NeedleSteering-v0:
  # --- paper hyperparameters (as training/configs/ppo.yaml) ---
  policy: needlesim.networks.PaperMlpPolicy
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  policy_kwargs:
    net_arch:
      pi: [64, 64]
      vf: [64, 64]
    pi_activations: [relu, tanh]
    vf_activations: [relu, linear]
    log_std_init: -1.5
  # --- run settings (not in the paper; see above) ---
  learning_rate: 1.0e-3
  batch_size: 256
  n_steps: 128
  n_epochs: 10
  n_timesteps: 1000000
  n_envs: 64
  vector_env: true
  start_pool: 64
  her: false
  # VecNormalize of the rewards only (the paper's rewards reach 1e4), in RL Zoo's syntax.
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  env_kwargs:  # gym.make keywords (EnvConfig fields)
    observation: goal
    action_mode: increment
    start_side: tumor
    start_filter: reachable
