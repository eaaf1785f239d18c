"""Upper bounds of every count and rate a user can ask for, and a memory check before big allocations.

A count without a bound is a hang or an out-of-memory kill waiting for a typo
(``--hold 1e9``, ``--starts-per-scene 100000000``). Each bound here is far above any real use
and is stated in the ``--help`` of the flags that take it (the command line parses them with
:func:`needlesim.commandline.bounded_int` / :func:`~needlesim.commandline.bounded_float`); the
library functions behind the flags check them too.

:func:`check_memory` refuses an allocation larger than the memory the machine has available
(``MemAvailable`` of ``/proc/meminfo``; skipped where that file does not exist), with a
``MemoryError``-free ``ValueError`` naming what would have been allocated.
"""

from __future__ import annotations

__all__ = [
    "MAX_CANDIDATES",
    "MAX_FPS",
    "MAX_HOLD_SECONDS",
    "MAX_ORBIT_FRAMES",
    "MAX_STARTS_PER_SCENE",
    "MAX_SUBJECTS",
    "MAX_TIME_LIMIT_S",
    "MAX_VIDEO_FRAMES",
    "MAX_VIDEO_SIDE",
    "available_memory",
    "check_memory",
]

MAX_FPS = 120.0
"""Largest frame rate of a video (frames per second)."""

MAX_HOLD_SECONDS = 60.0
"""Longest hold of a video's final frame (s)."""

MAX_ORBIT_FRAMES = 3600
"""Most orbit frames a video may add (10 turns in 1-degree steps)."""

MAX_VIDEO_FRAMES = 20_000
"""Most frames one video may have in all (growth + hold + orbit; about 11 min at 30 fps)."""

MAX_VIDEO_SIDE = 7680
"""Largest width or height of a rendered frame in pixels (8K)."""

MAX_SUBJECTS = 10_000
"""Most synthetic subjects ``needlesim phantom`` writes in one run."""

MAX_STARTS_PER_SCENE = 100_000
"""Most start points per scene of an evaluation (the paper uses 10)."""

MAX_CANDIDATES = 100_000
"""Most candidate entries of an entry search (the default is 64)."""

MAX_TIME_LIMIT_S = 86_400.0
"""Longest planning time limit per plan (s): a day (OMPL's default is 20 s)."""

MEMINFO = "/proc/meminfo"


def available_memory() -> int | None:
    """Bytes of memory available to new allocations (``MemAvailable``), or None if unknown."""
    try:
        with open(MEMINFO, encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_memory(nbytes: float, what: str, fraction: float = 0.5) -> None:
    """Raise ``ValueError`` if allocating ``nbytes`` for ``what`` would take more than
    ``fraction`` of the available memory (so a mistaken count fails at once, not after
    minutes of swapping or an OOM kill)."""
    available = available_memory()
    if available is not None and nbytes > fraction * available:
        raise ValueError(
            f"{what} would need about {nbytes / 2**30:,.1f} GiB of memory, more than "
            f"{fraction:.0%} of the {available / 2**30:,.1f} GiB available"
        )
