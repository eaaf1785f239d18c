"""The compiled kernels of fastrrt/aorrt/rcs (needlesim.planners.kernels): the same searches
as the numpy path on a fixed seed, the same grid values, and the numpy fallback when numba
cannot build them."""

from __future__ import annotations

import time
import warnings

import numpy as np
import pytest

from needlesim.env.clearance import GridClearance
from needlesim.kinematics import INSERTION_QUATERNION, Pose, step_batch
from needlesim.planners import kernels as kn
from needlesim.planners import make_planner
from needlesim.planners.sampling import SamplingConfig, _Search, kernel_context

from needlesim.synthetic import box_labels

from corridor_scenes import SHAPE, START, TARGET, blocked_scene, corridor_scene  # noqa: F401 (a fixture)


@pytest.fixture(scope="module")
def kernels() -> kn.Kernels:
    loaded = kn.load_kernels()
    assert loaded is not None and loaded.compiled, "numba is installed here: the kernels must build"
    return loaded


def _roll_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Differences of roll angles, wrapped to [-pi, pi) (atan2 may return -pi for pi)."""
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


def _grown_tree(scene, needle: str, anytime: bool, compiled, iterations: int, seed: int = 3):
    config = SamplingConfig(seed=seed, needle=needle)
    search = _Search(scene, config, Pose(START, INSERTION_QUATERNION), TARGET, np.random.default_rng(seed),
                     GridClearance(scene), anytime=anytime, compiled=compiled)
    search.began = time.perf_counter()
    for _ in range(iterations):
        search.iterate()
    return search


@pytest.mark.parametrize("needle", ["constant", "variable"])
@pytest.mark.parametrize("anytime", [False, True])
def test_compiled_search_equals_the_numpy_search_step_for_step(blocked_scene, kernels, needle, anytime) -> None:
    numpy_search = _grown_tree(blocked_scene, needle, anytime, None, 25)
    compiled_search = _grown_tree(blocked_scene, needle, anytime, kernel_context(blocked_scene, GridClearance(
        blocked_scene)), 25)
    a, b = numpy_search.tree, compiled_search.tree
    assert a.size == b.size > 100
    n = a.size
    np.testing.assert_array_equal(a.parents[:n], b.parents[:n])
    np.testing.assert_array_equal(a.depths[:n], b.depths[:n])
    np.testing.assert_array_equal(a.open[:n], b.open[:n])
    np.testing.assert_array_equal(a.failures[:n], b.failures[:n])
    # Scalar libm vs numpy's vectorised sin/cos: equal to rounding, not always bit for bit.
    np.testing.assert_allclose(a.positions[:n], b.positions[:n], rtol=0, atol=1e-9)
    np.testing.assert_allclose(_roll_gap(a.rolls[:n], b.rolls[:n]), 0.0, rtol=0, atol=1e-9)  # -pi == pi
    np.testing.assert_allclose(a.costs[:n], b.costs[:n], rtol=1e-12)
    assert numpy_search.best_node == compiled_search.best_node is not None
    assert numpy_search.counts == compiled_search.counts
    assert numpy_search.counts["exact_checks"] > 0  # the resumable exact-check path ran


@pytest.mark.parametrize("needle", ["constant", "variable"])
def test_compiled_plan_equals_the_numpy_plan(blocked_scene, kernels, needle) -> None:
    # (aorrt runs to its time limit, so its plans differ by how far each got: the
    # step-for-step test above covers it.)
    plans = [make_planner("fastrrt", seed=5, needle=needle, compiled=compiled).plan(blocked_scene, START)
             for compiled in (True, False)]
    compiled, numpy_plan = plans
    assert compiled.reached_target and numpy_plan.reached_target
    np.testing.assert_allclose(compiled.poses, numpy_plan.poses, rtol=0, atol=1e-9)
    np.testing.assert_allclose(_roll_gap(compiled.rolls, numpy_plan.rolls), 0.0, rtol=0, atol=1e-9)
    assert compiled.info["nodes"] == numpy_plan.info["nodes"]


def test_grid_lookup_is_the_clearance_grid_lookup(blocked_scene, kernels) -> None:
    grid = GridClearance(blocked_scene)
    pack = kn.pack_grid(grid)
    compiled = kn.compile_module(vars(kn), ("grid_value",))["grid_value"]
    rng = np.random.default_rng(0)
    points = rng.uniform([-5, -5, -5], [65, 65, 105], size=(300, 3))  # also outside the crops
    got = [compiled(pack.flat, pack.floats, pack.ints, pack.affine, pack.forward, *p) for p in points]
    np.testing.assert_array_equal(got, grid(points))


def test_step_kernel_matches_step_batch(kernels) -> None:
    rng = np.random.default_rng(1)
    q = rng.normal(size=(50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p, rolls, kappas = rng.normal(size=(50, 3)), rng.uniform(-np.pi, np.pi, 50), rng.uniform(0, 0.01, 50)
    compiled = kn.compile_module(vars(kn), ("step_one",))["step_one"]
    ends, quats = np.empty((50, 3)), np.empty((50, 4))
    for i in range(50):
        compiled(p[i], q[i], rolls[i], 5.0, kappas[i], ends[i], quats[i])
    want_p, want_q = step_batch(p, q, rolls, 5.0, kappas)
    np.testing.assert_allclose(ends, want_p, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quats, want_q, rtol=0, atol=1e-14)


def test_a_kernel_that_fails_to_build_falls_back_to_numpy_with_a_warning(blocked_scene, kernels,
                                                                         monkeypatch) -> None:
    reference = make_planner("fastrrt", seed=7, compiled=False).plan(blocked_scene, START)
    open_scene = corridor_scene(box_labels(SHAPE, (5, 5, 40), (12, 12, 50), 2))
    coarse = {"max_resolution": 0, "cell_mm": 4.0, "heading_cell_rad": 0.2, "time_limit": 60.0}
    rcs_compiled = make_planner("rcs", **coarse).plan(open_scene, START)

    def broken(*args, **kwargs):
        raise RuntimeError("LLVM is not available")

    monkeypatch.setattr(kn, "compile_module", broken)
    kn.load_kernels.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="numpy path"):
            assert kn.load_kernels() is None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            fallback = make_planner("fastrrt", seed=7).plan(blocked_scene, START)
            rcs_python = make_planner("rcs", **coarse).plan(open_scene, START)
    finally:
        kn.load_kernels.cache_clear()
    assert fallback.reached_target and fallback.info["nodes"] == reference.info["nodes"]
    np.testing.assert_array_equal(fallback.poses, reference.poses)  # the numpy path itself
    # rcs without numba runs the same kernels as plain Python: the same (resolution-optimal) plan.
    assert rcs_python.info["compiled"] is False and rcs_compiled.info["compiled"] is True
    assert rcs_python.info["levels"][0]["outcome"] == rcs_compiled.info["levels"][0]["outcome"] == "solved"
    np.testing.assert_allclose(rcs_python.poses, rcs_compiled.poses, rtol=0, atol=1e-9)


def test_build_or_warn_returns_the_build_or_none_with_one_warning(monkeypatch: pytest.MonkeyPatch) -> None:
    """A failing kernel build falls back (None) with a warning naming what and the fallback;
    NEEDLESIM_NO_NUMBA skips the build silently."""
    build_or_warn = kn.build_or_warn
    monkeypatch.delenv("NEEDLESIM_NO_NUMBA", raising=False)
    assert build_or_warn(lambda: "kernels", "compiled x", "use numpy") == "kernels"

    def broken() -> None:
        raise RuntimeError("no LLVM")

    with pytest.warns(RuntimeWarning, match=r"compiled x unavailable \(RuntimeError: no LLVM\); use numpy"):
        assert build_or_warn(broken, "compiled x", "use numpy") is None
    monkeypatch.setenv("NEEDLESIM_NO_NUMBA", "1")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert build_or_warn(broken, "compiled x", "use numpy") is None
