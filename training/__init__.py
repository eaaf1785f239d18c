"""Checkout shortcuts: ``python -m training.sac|ppo|ddpg|evaluate`` run ``needlesim.training.*``.

The training code lives in :mod:`needlesim.training` (the wheel installs no top-level
``training`` package); these modules exist only in a source checkout so that the design's main
job, ``python -m training.sac``, keeps working from the project's root.
"""
