"""Everything written from ``plans.csv``: tables, statistics, box plots and ``report.md``.

``write_outputs`` can be re-run on a finished (or partial) results folder at any time; every
file is written atomically.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from needlesim.evaluation.paper import PAPER_NAMES, PAPER_TABLES, PAPER_TESTS, paper_table
from needlesim.evaluation.plots import box_plots
from needlesim.evaluation.specs import METRICS, PAPER_METRICS
from needlesim.evaluation.statistics import (
    StatsConfig, compare_metrics, comparison_frames, success_cochran, success_rates,
)
from needlesim.evaluation.tables import QUANTILE_COLUMNS, markdown_table, metric_markdown, quantile_table
from needlesim.atomic import atomic_write_text
from needlesim.task import PAPER_TASK

POPULATIONS = ("success", "common", "valid", "all")


@dataclass(frozen=True)
class ReportConfig:
    """What the report covers.

    Attributes:
        population: rows the metric tables and tests use: ``"success"`` (plans that reached
            the target without contact, default), ``"common"`` (successful plans of the
            problems that every planner solved: a like-for-like comparison), ``"valid"`` (rows
            that were planned and validated, successful or not, i.e. no error) or ``"all"``.
        alpha: significance level (paper: 0.05).
        planner_order: row order of the tables (others follow alphabetically).
        provenance: lines about the run (command, seed, machine) printed at the top.
        example_viewers: 3-D viewers of this many example problems linked from ``report.html``
            (needs the run's saved plans and scene files; 0 for none).
        oracle: the solvability oracle's per-problem verdicts (``oracle.csv``,
            :mod:`needlesim.evaluation.oracle`), or None; with them the success table gains
            ``open_*`` columns (problems the oracle does not prove unsolvable).
        problem_notes: lines about how the problems were drawn (the open protocol's
            screening and per-scene shortfalls), printed under the problem count.
    """

    population: str = "success"
    alpha: float = 0.05
    planner_order: tuple[str, ...] = ("rrt", "ddpg", "sac", "ppo")
    provenance: tuple[str, ...] = field(default_factory=tuple)
    example_viewers: int = 3
    oracle: Any = None
    problem_notes: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if self.population not in POPULATIONS:
            raise ValueError(f"population must be one of {', '.join(POPULATIONS)}, got {self.population!r}")


def select_population(plans: pd.DataFrame, population: str) -> pd.DataFrame:
    """The rows of ``plans`` that the metric tables and tests use (see :class:`ReportConfig`)."""
    if population == "success":
        return plans[plans["success"].astype(bool)]
    if population == "common":
        solved = plans[plans["success"].astype(bool)]
        keys = solved["scene_id"].astype(str) + "/" + solved["start_index"].astype(str)
        everyone = keys.groupby(keys).size() == plans["planner"].nunique()
        return solved[keys.map(everyone)]
    if population == "valid":
        return plans[plans["status"] != "error"]
    if population == "all":
        return plans
    raise ValueError(f"population must be one of {', '.join(POPULATIONS)}, got {population!r}")


def planner_order(plans: pd.DataFrame, preferred: Sequence[str]) -> list[str]:
    """Planners of ``plans``: those in ``preferred`` first, in that order, then the rest sorted."""
    present = set(plans["planner"].astype(str))
    return [p for p in preferred if p in present] + sorted(present - set(preferred))


def _comparison_table(ours: pd.DataFrame, metric: str, order: Sequence[str]) -> pd.DataFrame:
    """needlesim's rows and the paper's rows of one metric, interleaved per planner."""
    paper = paper_table(metric)
    rows, index = [], []
    names = list(order) + [n.lower() for n in (paper.index if paper is not None else []) if n.lower() not in order]
    for name in names:
        if name in ours.index:
            rows.append({"source": "needlesim", **ours.loc[name, list(QUANTILE_COLUMNS)].to_dict(),
                         "n": int(ours.loc[name, "n"])})
            index.append(name)
        label = PAPER_NAMES.get(name)
        if paper is not None and label in paper.index:
            rows.append({"source": "paper", **paper.loc[label].to_dict(), "n": math.nan})  # n not stated
            index.append(label)
    return pd.DataFrame(rows, index=pd.Index(index, name="planner"))


def _status_table(plans: pd.DataFrame, order: Sequence[str]) -> pd.DataFrame:
    table = pd.crosstab(plans["planner"].astype(str), plans["status"].astype(str))
    return table.reindex([p for p in order if p in table.index])


def _reachable_mask(plans: pd.DataFrame) -> pd.Series:
    """Rows whose problem is geometrically reachable (a property of the problem, so the flag of
    any planner's row for that scene and start, error rows having none)."""
    flags = plans["reachable"].map(lambda v: str(v).strip().lower() in ("true", "1", "1.0"))
    problem = plans["scene_id"].astype(str) + "/" + plans["start_index"].astype(str)
    return problem.map(flags.groupby(problem).any())


def _success_table(plans: pd.DataFrame, order: Sequence[str], oracle: Any = None) -> pd.DataFrame:
    """Success rate with Wilson interval over every problem, over the reachable ones and
    (with the oracle's verdicts) over the problems the oracle leaves open."""
    rates = success_rates(plans).set_index("planner")
    subsets = {"reachable": _reachable_mask(plans)}
    if oracle is not None:
        # lazy: loads FCL, trimesh, scipy; needed only when this runs
        from needlesim.evaluation.oracle import open_mask

        subsets["open"] = open_mask(plans, oracle)
    for prefix, mask in subsets.items():
        subset = plans[mask]
        on_subset = success_rates(subset).set_index("planner") if len(subset) else None
        for column in ("n", "successes", "rate", "ci_low", "ci_high"):
            name = f"{prefix}_{column}"
            rates[name] = on_subset[column] if on_subset is not None else math.nan
        rates[f"{prefix}_n"] = rates[f"{prefix}_n"].fillna(0).astype(int)
        rates[f"{prefix}_successes"] = rates[f"{prefix}_successes"].fillna(0).astype(int)
    return rates.reindex([p for p in order if p in rates.index])


def _format_p(p: float) -> str:
    """A p-value for a table cell."""
    if p is None or not math.isfinite(p):
        return "–"
    return "< 1e-4" if p < 1e-4 else f"{p:.4f}"


def _p_text(p: float) -> str:
    """A p-value for a sentence: ``p = 0.0123`` or ``p < 1e-4``."""
    cell = _format_p(p)
    return f"p {cell}" if cell.startswith("<") else f"p = {cell}"


def _statistics_markdown(summary: pd.DataFrame, pairwise: pd.DataFrame) -> str:
    lines = ["| metric | n | Bartlett T | Bartlett p | equal var. | test | F | df | p | Kruskal H | Kruskal p "
             "| post hoc | note |", "|" + "---|" * 13]
    for r in summary.itertuples(index=False):
        df = "–" if not math.isfinite(r.omnibus_df1) else f"{r.omnibus_df1:.0f}, {r.omnibus_df2:.1f}"
        stat = "–" if not math.isfinite(r.omnibus_F) else f"{r.omnibus_F:.3f}"
        bart = "–" if not math.isfinite(r.bartlett_statistic) else f"{r.bartlett_statistic:.3f}"
        kh = "–" if not math.isfinite(r.kruskal_H) else f"{r.kruskal_H:.3f}"
        lines.append(f"| {r.metric} | {r.n} | {bart} | {_format_p(r.bartlett_p)} | "
                     f"{'yes' if r.equal_variances else 'no'} | {r.omnibus or '–'} | {stat} | {df} | "
                     f"{_format_p(r.omnibus_p)} | {kh} | {_format_p(r.kruskal_p)} | {r.posthoc or '–'} | "
                     f"{r.note} |")
    text = "\n".join(lines) + "\n"
    if len(pairwise):
        text += "\n**Pairwise post hoc comparisons**\n\n| metric | test | A | B | mean A | mean B | diff | p | " \
                "significant |\n|" + "---|" * 9 + "\n"
        for r in pairwise.itertuples(index=False):
            text += (f"| {r.metric} | {r.posthoc} | {r.A} | {r.B} | {r.mean_A:.4g} | {r.mean_B:.4g} | "
                     f"{r.diff:.4g} | {_format_p(r.p)} | {'yes' if r.significant else 'no'} |\n")
    return text


def write_outputs(plans: pd.DataFrame, out_dir: str | Path, config: ReportConfig = ReportConfig()) -> dict[str, Path]:
    """Write tables (Markdown + CSV), statistics, box plots and ``report.md`` into ``out_dir``.

    Returns the written paths by name. Raises ``ValueError`` if ``plans`` has no rows.
    """
    if plans is None or len(plans) == 0:
        raise ValueError("no plans to report on: plans.csv is empty")
    out_dir = Path(out_dir)
    order = planner_order(plans, config.planner_order)
    rows = select_population(plans, config.population)
    written: dict[str, Path] = {}

    def put(name: str, relative: str, text: str) -> None:
        written[name] = atomic_write_text(out_dir / relative, text)

    tables_md = [f"# Metric tables ({config.population} plans)\n"]
    for spec in METRICS:
        table = quantile_table(rows, spec.key, order=order)
        put(f"table_{spec.key}_csv", f"tables/{spec.key}.csv", table.to_csv(float_format="%.6g"))
        markdown = metric_markdown(table, spec)
        put(f"table_{spec.key}_md", f"tables/{spec.key}.md", markdown)
        tables_md.append(markdown)
    put("tables_md", "tables.md", "\n".join(tables_md))

    stats_config = StatsConfig(alpha=config.alpha)
    comparisons = compare_metrics(rows, [m.key for m in METRICS], stats_config)
    summary, pairwise = comparison_frames(comparisons)
    put("statistics_csv", "statistics.csv", summary.to_csv(index=False, float_format="%.6g"))
    put("pairwise_csv", "pairwise.csv", pairwise.to_csv(index=False, float_format="%.6g"))
    put("statistics_md", "statistics.md", f"# Statistics ({config.population} plans, alpha {config.alpha})\n\n"
        + _statistics_markdown(summary, pairwise))

    success = _success_table(plans, order, config.oracle)
    cochran = success_cochran(plans)
    put("success_csv", "success.csv", success.to_csv(float_format="%.6g"))
    (out_dir / "figures").mkdir(parents=True, exist_ok=True)
    paper_means = {metric: {name.lower(): values[3] for name, values in table.items()}
                   for metric, table in PAPER_TABLES.items()}
    written["fig5"] = box_plots(rows, PAPER_METRICS, out_dir / "figures" / "fig5_boxplots.png", order=order,
                                title=f"needlesim, {config.population} plans (cf. paper Fig. 5)", reference=paper_means)
    extras = [m for m in METRICS if m.paper_table is None]
    written["extras_fig"] = box_plots(rows, extras, out_dir / "figures" / "extra_boxplots.png", order=order,
                                      title=f"needlesim extras, {config.population} plans")
    put("report_md", "report.md", _report_text(plans, rows, order, success, cochran, summary, comparisons, config))
    from needlesim.render.report_html import write_report_html  # report.html: figures embedded, 3-D viewers linked

    written["report_html"] = write_report_html(out_dir, n_examples=config.example_viewers)
    return written


def _report_text(plans: pd.DataFrame, rows: pd.DataFrame, order: Sequence[str], success: pd.DataFrame,
                 cochran: dict[str, Any], summary: pd.DataFrame, comparisons: list, config: ReportConfig) -> str:
    scenes = plans["scene_id"].nunique()
    starts = plans.groupby("scene_id")["start_index"].nunique().max()
    out = ["# needlesim benchmark report", ""]
    out += [f"- {line}" for line in config.provenance]
    out += [f"- problems: {scenes} scene(s) x {starts} start(s); planners: {', '.join(order)}; "
            f"{len(plans)} plan rows",
            f"- metric tables and tests use the **{config.population}** plans ({len(rows)} rows); success rates "
            "use every row",
            "- paper: 68 test volumes x 10 starts = 680 trajectories per planner "
            "(FNPG-NH, section IV, Tables I-V)",
            *[f"- {line}" for line in config.problem_notes], ""]
    per_problem = _reachable_mask(plans).groupby([plans["scene_id"], plans["start_index"]]).first()
    reachable_problems, problems = int(per_problem.sum()), len(per_problem)
    task = PAPER_TASK
    out += ["## Success", "", "Success = the plan passed `needlesim.validation.validate_plan` (reaches the "
            f"{task.target_radius:g} mm target sphere without touching a ventricle or vessel and within "
            f"{task.max_insertion:g} mm). Wilson 95 % intervals. "
            "The `reachable_*` columns restrict to the problems whose target sphere is geometrically reachable "
            f"from the start (insertion frame, curvature <= {task.kappa:g} /mm, {task.max_insertion:g} mm, "
            "obstacles ignored; "
            "`shortest_feasible_length_mm`): no bevel-tip needle can succeed on the others (the rigid "
            "`straight` reference is re-aimed, so it can).", "",
            markdown_table(success, decimals={c: 3 for c in success.columns if c.endswith(("rate", "ci_low", "ci_high"))},
                           index_label="planner"),
            f"Problems with a reachable target: {reachable_problems} of {problems}.", "",
            *_oracle_lines(plans, config.oracle),
            _cochran_sentence(cochran), "",
            "Plan status counts:", "", markdown_table(_status_table(plans, order), index_label="planner"), ""]
    by_metric = {c.metric: c for c in comparisons}
    out += ["## The paper's metrics beside the paper's tables", ""]
    for spec in PAPER_METRICS:
        ours = quantile_table(rows, spec.key, order=order)
        table = _comparison_table(ours, spec.key, order)
        out += [f"### Table {spec.paper_table}: {spec.label}", "",
                markdown_table(table, decimals={**{c: spec.decimals for c in QUANTILE_COLUMNS}, "n": 0},
                               index_label="planner"),
                f"- needlesim: {_test_sentence(by_metric[spec.key])}",
                f"- paper: {PAPER_TESTS[spec.key]}", ""]
    out += ["## needlesim's extra metrics", ""]
    for spec in METRICS:
        if spec.paper_table is None:
            out += [metric_markdown(quantile_table(rows, spec.key, order=order), spec),
                    f"- {_test_sentence(by_metric[spec.key])}", ""]
    out += ["## Files", "", "`plans.csv` (one row per planner x scene x start), `starts.csv`, `tables/*.csv|md`, "
            "`tables.md`, `statistics.csv|md`, `pairwise.csv`, `success.csv`, `figures/fig5_boxplots.png`, "
            "`figures/extra_boxplots.png`, `run.json` (throughput).", ""]
    return "\n".join(out)


def _oracle_lines(plans: pd.DataFrame, oracle: Any) -> list[str]:
    """The oracle's verdict counts (a paragraph of the report), or nothing without verdicts."""
    if oracle is None or not len(oracle):
        return []
    counts = oracle["oracle_status"].value_counts()
    proved = oracle[oracle["oracle_status"] == "unreachable"]
    by_test = ", ".join(f"{test} {n}" for test, n in proved["oracle_test"].value_counts().items())
    per_problem = _reachable_mask(plans).groupby([plans["scene_id"].astype(str), plans["start_index"].astype(int)]).first()
    keys = list(zip(proved["scene_id"].astype(str), proved["start_index"].astype(int)))
    reachable_proved = int(sum(bool(per_problem.get(k, False)) for k in keys))
    return [f"The solvability oracle (`needlesim.reachability.solvability`, `oracle.csv`; docs/planners.md) proves "
            f"{int(counts.get('unreachable', 0))} of {len(oracle)} problems unsolvable ({by_test or 'none'}; "
            f"{reachable_proved} of them pass the reachable test above) and leaves "
            f"{len(oracle) - int(counts.get('unreachable', 0))} open ({int(counts.get('connected', 0))} connected, "
            f"{int(counts.get('unknown', 0))} unknown); the `open_*` columns restrict to the open problems.", ""]


def _cochran_sentence(cochran: dict[str, Any]) -> str:
    head = f"{cochran['test']} for equal success rates on the {cochran['problems']} problems every planner ran: "
    if not math.isfinite(cochran["Q"]):
        return head + "undefined (fewer than two planners, or no problem on which they disagree)."
    return head + f"Q = {cochran['Q']:.3f}, dof = {cochran['dof']}, {_p_text(cochran['p'])}."


def _test_sentence(comparison: Any) -> str:
    if not comparison.omnibus:
        return f"no test ({comparison.note})"
    verdict = "equal" if comparison.equal_variances else "unequal"
    omnibus = (f"{comparison.omnibus} F = {comparison.omnibus_statistic:.3f}, {_p_text(comparison.omnibus_p)}"
               if math.isfinite(comparison.omnibus_statistic) else f"{comparison.omnibus} undefined")
    text = (f"Bartlett {_p_text(comparison.bartlett_p)} ({verdict} variances); {omnibus}; "
            f"Kruskal-Wallis {_p_text(comparison.kruskal_p)}; {comparison.posthoc}: ")
    pairs = comparison.pairwise
    significant = [f"{r.A} vs {r.B} ({_p_text(r.p)})" for r in pairs.itertuples() if r.significant]
    text += ("significant pairs " + ", ".join(significant)) if significant else "no significant pair"
    if comparison.note:
        text += f" ({comparison.note})"
    return text
