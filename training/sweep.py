"""``python -m training.sweep`` in a checkout: runs :mod:`needlesim.training.sweep` (the installed name)."""

import runpy

if __name__ == "__main__":
    runpy.run_module("needlesim.training.sweep", run_name="__main__", alter_sys=True)
