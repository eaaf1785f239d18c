# Search space of results/sweeps/ppo_vector_grid (python -m training.sweep --space): RL Zoo
# hyperparameter names, 2 x 2 x 2 = 8 grid points around ppo_vector.yaml's values.
learning_rate: [3.0e-4, 1.0e-3]          # the paper's, and ppo_vector.yaml's
policy_kwargs.log_std_init: [-1.5, -1.0] # initial action std 0.22 (ppo_vector.yaml) or 0.37
n_epochs: [5, 10]                        # PPO epochs per rollout (ppo_vector.yaml: 10)
