"""``python -m training.evaluate`` in a checkout: runs :mod:`needlesim.training.evaluate` (the installed name)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("needlesim.training.evaluate", run_name="__main__", alter_sys=True)
