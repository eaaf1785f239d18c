"""Deep-RL training of needle-steering policies (SAC, PPO, DDPG) with stable-baselines3.

``python -m training.sac`` / ``training.ppo`` / ``training.ddpg`` share one core
(:mod:`needlesim.training.core`); hyperparameters live in ``needlesim/training/configs/<algo>.yaml``.
Load trained models with :func:`needlesim.training.loading.load_model` (trusted files only: SB3 zips
carry pickled code).
"""
