algo: ppo
seed: 0
env_id: needlesim/NeedleSteering-v0
hyperparameters:
  policy: PaperMlpPolicy
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  learning_rate: 0.001
  batch_size: 256
  n_steps: 128
  n_epochs: 10
  policy_kwargs:
    net_arch:
      pi:
      - 64
      - 64
      vf:
      - 64
      - 64
    pi_activations:
    - relu
    - tanh
    vf_activations:
    - relu
    - linear
    log_std_init: -1.5
  n_timesteps: 1000000
  n_envs: 64
  observation: goal
  her: false
  her_kwargs: {}
  env_kwargs:
    observation: goal
    action_mode: increment
    start_side: tumor
    start_filter: reachable
    execution_noise: default
  normalize:
    norm_obs: false
    norm_reward: true
  vector_env: true
  start_pool: 64
env_config:
  observation: goal
  action_mode: increment
  max_angle: 3.141592653589793
  reward:
    closer: 1.0
    away: -1.0
    out_of_bounds: -1.0
    obstacle: -1000.0
    tumor: 1000.0
    target: 10000.0
    tumor_mode: once
    clearance: 0.0
    clearance_margin: 5.0
  step_length: 5.0
  kappa: 0.01
  curvature_model: constant
  max_insertion: 150.0
  target_radius: 5.0
  needle_radius: 0.0
  start_side: tumor
  start_width: 35.0
  start_length: 100.0
  midline_gap: 15.0
  start_filter: reachable
  probe_angles: 8
  probe_distances:
  - 5.0
  - 10.0
  - 20.0
  probe_scale: 20.0
  render_width: 640
  render_height: 480
  tissue_model: uniform
  execution_noise: default
train_scenes:
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI102-Synth-0002.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI104-Synth-0004.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI112-Synth-0012.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI121-Synth-0021.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI122-Synth-0022.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI132-Synth-0032.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI134-Synth-0034.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI143-Synth-0043.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI144-Synth-0044.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI148-Synth-0048.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI150-Synth-0050.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI152-Synth-0052.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI153-Synth-0053.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI154-Synth-0054.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI156-Synth-0056.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI157-Synth-0057.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI173-Synth-0073.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI175-Synth-0075.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI179-Synth-0079.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI183-Synth-0083.npz
eval_scenes:
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI101-Synth-0001.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI103-Synth-0003.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI105-Synth-0005.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI106-Synth-0006.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI107-Synth-0007.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI108-Synth-0008.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI109-Synth-0009.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI110-Synth-0010.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI111-Synth-0011.npz
- /root/.cache/needlesim/cohort-541701499def/scenes/IXI113-Synth-0013.npz
eval_starts: 10
eval_seed: 20240
checkpoint_freq: 10000
device: cpu
command:
- python
- -m
- training.ppo
- --config
- needlesim/training/configs/ppo_vector.yaml
- --set
- env_kwargs.execution_noise=default
- --seed
- '0'
- --threads
- '1'
- --no-progress
- --video-episodes
- '0'
- --out
- runs/ppo_vec_noisy_s0
versions:
  python: 3.11.7
  stable_baselines3: 2.9.2
  torch: 2.13.0+cpu
  numpy: 2.4.6
