"""The statistics choose the paper's tests on synthetic samples with known outcomes."""

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from needlesim.evaluation.statistics import (
    GAMES_HOWELL, ONE_WAY_ANOVA, TUKEY_HSD, WELCH_ANOVA, StatsConfig, compare_metric, comparison_frames,
    success_cochran, success_rates,
)


def frame(samples: dict[str, np.ndarray], metric: str = "y") -> pd.DataFrame:
    return pd.DataFrame({"planner": np.concatenate([[k] * len(v) for k, v in samples.items()]),
                         metric: np.concatenate(list(samples.values()))})


def test_equal_variances_choose_anova_and_tukey():
    rng = np.random.default_rng(1)
    samples = {"a": rng.normal(0, 1, 200), "b": rng.normal(0.5, 1, 200), "c": rng.normal(3, 1, 200)}
    result = compare_metric(frame(samples), "y")
    assert result.bartlett_p > 0.05 and result.equal_variances
    assert result.omnibus == ONE_WAY_ANOVA and result.posthoc == TUKEY_HSD
    f, p = stats.f_oneway(*samples.values())
    assert result.omnibus_statistic == pytest.approx(f) and result.omnibus_p == pytest.approx(p)
    assert result.omnibus_p < 0.05
    pairs = {(r.A, r.B): r.significant for r in result.pairwise.itertuples()}
    assert pairs[("a", "c")] and pairs[("b", "c")]


def test_unequal_variances_choose_welch_and_games_howell():
    rng = np.random.default_rng(2)
    samples = {"a": rng.normal(0, 1, 150), "b": rng.normal(0, 10, 150), "c": rng.normal(5, 3, 150)}
    result = compare_metric(frame(samples), "y")
    assert result.bartlett_p < 0.05 and not result.equal_variances
    assert result.omnibus == WELCH_ANOVA and result.posthoc == GAMES_HOWELL
    assert result.omnibus_df2 < 3 * 150 - 3  # Welch's fractional denominator df
    pairs = {(r.A, r.B): r for r in result.pairwise.itertuples()}
    assert pairs[("a", "c")].significant and not pairs[("a", "b")].significant
    assert np.isfinite(pairs[("a", "b")].df)


def test_a_constant_group_means_unequal_variances_and_is_left_out_of_welch():
    # The paper's DDPG total rotation is 0 everywhere.
    rng = np.random.default_rng(3)
    samples = {"ddpg": np.zeros(50), "sac": rng.normal(750, 300, 50), "ppo": rng.normal(1800, 400, 50)}
    result = compare_metric(frame(samples), "y")
    assert not result.equal_variances and result.omnibus == WELCH_ANOVA
    assert "ddpg" in result.note
    assert result.omnibus_df1 == 1  # Welch on sac and ppo only
    assert set(map(tuple, result.pairwise[["A", "B"]].to_numpy())) == {("ddpg", "ppo"), ("ddpg", "sac"),
                                                                       ("ppo", "sac")}
    assert result.pairwise["significant"].all()


def test_non_finite_values_and_tiny_groups_are_dropped():
    rng = np.random.default_rng(4)
    data = frame({"a": np.r_[rng.normal(0, 1, 30), np.nan, np.inf], "b": rng.normal(1, 1, 30), "c": [1.0]})
    result = compare_metric(data, "y")
    assert result.groups == ("a", "b") and result.n == 60
    assert "c" in result.note
    one = compare_metric(frame({"a": rng.normal(0, 1, 10)}), "y")
    assert not one.omnibus and np.isnan(one.omnibus_p) and "fewer than two groups" in one.note
    summary, pairwise = comparison_frames([result, one])
    assert list(summary["metric"]) == ["y", "y"] and len(pairwise) == 1


def test_bad_arguments_raise():
    with pytest.raises(KeyError, match="nope"):
        compare_metric(frame({"a": np.zeros(3)}), "nope")
    with pytest.raises(ValueError, match="alpha"):
        StatsConfig(alpha=1.5)


def test_wilson_intervals_match_published_values():
    data = pd.DataFrame({"planner": ["a"] * 10 + ["b"] * 10,
                         "success": [True] * 7 + [False] * 3 + [False] * 10})
    table = success_rates(data).set_index("planner")
    # Wilson score 95 % interval for 7/10: (0.3968, 0.8922); for 0/10: (0, 0.2775)
    assert table.loc["a", "rate"] == 0.7
    assert table.loc["a", "ci_low"] == pytest.approx(0.3968, abs=1e-4)
    assert table.loc["a", "ci_high"] == pytest.approx(0.8922, abs=1e-4)
    assert table.loc["b", "ci_low"] == pytest.approx(0.0, abs=1e-12)
    assert table.loc["b", "ci_high"] == pytest.approx(0.2775, abs=1e-4)


def test_cochran_on_shared_problems():
    problems = pd.DataFrame({"scene_id": np.repeat(["s0", "s1"], 10), "start_index": np.tile(np.arange(10), 2)})
    good = problems.assign(planner="good", success=True)
    bad = problems.assign(planner="bad", success=np.arange(20) % 5 == 0)
    result = success_cochran(pd.concat([good, bad]))
    assert result["problems"] == 20 and result["dof"] == 1
    assert result["p"] < 0.01
    same = success_cochran(pd.concat([good, good.assign(planner="twin")]))
    assert np.isnan(same["p"])
