"""Where the needle enters: the start region, the entry search, the entry-quality map.

- :mod:`needlesim.entry.region`: the paper's start region (III-B4, Fig. 3), start points on
  the brain surface (kernel: the environment and the anatomy report draw starts from it);
- :mod:`needlesim.entry.search`: every planner searches the region for its own entry
  (application: plans with the planners, ranks with the evaluation metrics);
- :mod:`needlesim.entry.quality_map`: the region seen from above, each entry judged by the
  oracle and the search (application).

This package module imports none of them, so importing the region never loads the planners.
"""
