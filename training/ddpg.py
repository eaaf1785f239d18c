"""``python -m training.ddpg`` in a checkout: runs :mod:`needlesim.training.ddpg` (the installed name)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("needlesim.training.ddpg", run_name="__main__", alter_sys=True)
