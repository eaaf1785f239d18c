"""``python -m training.sac`` in a checkout: runs :mod:`needlesim.training.sac` (the installed name)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("needlesim.training.sac", run_name="__main__", alter_sys=True)
