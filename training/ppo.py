"""``python -m training.ppo`` in a checkout: runs :mod:`needlesim.training.ppo` (the installed name)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("needlesim.training.ppo", run_name="__main__", alter_sys=True)
