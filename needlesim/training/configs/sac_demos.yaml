# SAC that learns from the sampling planner's demonstrations (issue 23):
#
#   python -m training.sac --config demos
#
# The paper's hyperparameters (networks, learning rate, buffer, batch, gamma, tau) are sac.yaml's;
# what is added (needlesim/training/demonstrations.py; measured in docs/training.md, "Learning from
# the planners' demonstrations"):
#
# - demonstrations: fastrrt plans the start pool's 1,280 training problems (20 train scenes x 64);
#   each solution is replayed through the env, so its transitions carry the paper's reward; they
#   are cloned into the actor (bc_steps), added to the replay buffer and used for a critic warm-up
#   with the actor held fixed (critic_steps) before the first env step.
# - vector_env + start_pool 64: the demonstrations start at the pool's starts, where the training
#   episodes start (no second draw through the solvability oracle).
# - ent_coef auto_0.1: the entropy temperature starts at 0.1 instead of SB3's 1.0, which would first
#   push the cloned actor back towards uniform rolls.
#
# NOT the default of python -m training.sac: in the runs made this session (load average 20-34 on
# the 2 cores) the cloned actor reached 31-32 % held-out and SAC's fine-tuning did not improve it
# within the steps that could be run; sac.yaml (--config paper) stays the default. This file is not
# RL-Zoo compatible (vector_env, start_pool, demonstrations are needlesim keys).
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
  vector_env: true
  start_pool: 64
  ent_coef: auto_0.1
  demonstrations:
    planner: fastrrt
    time_limit: 1.0
    seed: 0
    bc_steps: 3000
    critic_steps: 1000
  env_kwargs:  # gym.make keywords (EnvConfig fields)
    observation: goal  # + target in the tip frame and its distance (11-D)
    action_mode: increment  # the action is the roll of the needle (bicycle-model input)
    start_side: tumor  # paper's future-work (1): starts on the tumor's side; "either" is the paper's region
    # Only starts from which the target is reachable under the 100 mm turning radius (docs/
    # environment.md): with the paper's draw most episodes cannot be won and 10 minutes of SAC
    # learn 4 % held-out success; with this 68 % (random policy: 6 %). "any" is the paper's draw.
    start_filter: reachable
