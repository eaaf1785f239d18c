"""Plan files given to the drawing and export commands (render, slices, view, export).

Nothing a plan file claims is shown as is: each is read with ``Plan.load_json``, refused when
it lies outside the scene, and re-validated against the scene
(:func:`needlesim.validation.revalidated`), so the pictures and exports show the validator's
verdict; a warning names any difference from the file's claim.
"""

from __future__ import annotations

from typing import Any, Sequence


def load_plans(scene: Any, paths: Sequence[str], flag: str) -> list[Any]:
    """The plans of ``paths`` (given with ``flag``, e.g. ``--plan``), re-validated on ``scene``.

    Raises:
        ValueError: a file that is not a readable plan JSON, or a plan outside the scene.
    """
    # lazy: keeps `needlesim --help` fast (the validator loads FCL, trimesh)
    from needlesim.plan import Plan
    from needlesim.validation import revalidated

    plans = []
    for path in paths:
        try:
            plan = Plan.load_json(path)
        except (OSError, ValueError, KeyError) as error:
            raise ValueError(f"{flag} {path}: not a readable plan JSON ({error})") from None
        plans.append(revalidated(scene, plan, f"{flag} {path}"))
    return plans
