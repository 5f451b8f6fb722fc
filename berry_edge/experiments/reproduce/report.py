"""What `reproduce` writes: per table DIR/TABLE/{missions.csv, summary.csv, comparison.csv,
*.png, report.md}, and for several tables the index DIR/report.md.

The tidy files are CSV: at the paper's budget the largest (voltage, 29 cases x 500 maps x 2
missions) is about 29,000 rows and 4 MB, written and read back in well under a second, so
Parquet would bring a dependency (pyarrow) and no measurable gain.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from berry_edge.constants import ROBUST_FRACTION
from berry_edge.experiments.evaluate import summarize
from berry_edge.experiments.reproduce.figures import FIGURES
from berry_edge.experiments.reproduce.shapes import SHAPES
from berry_edge.experiments.reproduce.stats import (
    AGREES,
    CLASSES,
    DIFFERS,
    FACTOR_RESOLUTION,
    FITTED,
    GRID_RESOLUTION,
    NOT_RUN,
    PAPER_MISSIONS,
    PREDICTED,
    RELATIVE_RESOLUTION,
    UNRESOLVED,
    VERDICTS,
    Comparison,
)
from berry_edge.experiments.reproduce.tables import Results, Table
from berry_edge.runio import atomic_path, write_csv
from berry_edge.stats import RESAMPLES

REPORT = "report.md"
INTERVALS = (
    f"95 % intervals are percentile bootstraps ({RESAMPLES:,} resamples, seeded) over fault "
    "maps (over dies for the on-device table), the same resampled maps for every case of the "
    "table, so differences between cases are paired. Every paper number is `fitted` (a "
    "calibration target: a constant of this project was fixed to reproduce it, and the row "
    "names it) or `predicted`; agreement is counted among predicted numbers. Verdict of a "
    "sampled number: `agrees` when the 95 % interval of ours - paper contains 0, its halves "
    "combining in quadrature ours and the paper's own sampling error (assumed: the paper "
    f"evaluates {PAPER_MISSIONS} fault maps per case, one mission each, so a success rate it "
    f"prints is a binomial proportion over {PAPER_MISSIONS} missions, and any other number "
    "has our interval scaled by sqrt(our missions / "
    f"{PAPER_MISSIONS})), give or take its last printed digit; `unresolved` instead of agrees "
    f"when our interval is wider than {RELATIVE_RESOLUTION:.0%} of the paper's value (a "
    f"voltage: covers more than {GRID_RESOLUTION} grid points; a robust BER or a ratio of "
    f"them: spans more than a factor {FACTOR_RESOLUTION:g}). Model numbers (no sampling "
    "error) agree within the stated tolerance. Every `differs` has a class: `simulator` "
    "(another world, policy or simulator: not expected to match), `model` (a named "
    "simplification of this project's models), `statistics` (the criterion or the "
    "resolution), `learning` (the learned result differs). Changes are against the "
    "paper's reference, the classical policy at 1 V (the verdict's); `vs same policy at 1 V` "
    "isolates the voltage.")
SHAPES_TEXT = (
    "The shapes the paper argues from, checked with the same verdict rule and paired "
    "intervals; the paper's values are derived from its own table. Robust BER: the p where a "
    f"policy's success falls below {ROBUST_FRACTION:.0%} of its own error-free rate, "
    "interpolated linearly in log p between grid points (censored at the grid's ends).")


@dataclass(frozen=True)
class Outcome:
    """One table's counts for the index: verdicts of its predicted and of its fitted numbers
    and of its shape checks, `differs` rows (numbers and shape checks) per class, and its
    fitted rows (the index lists them with their residuals)."""

    table: str
    predicted: dict[str, int]
    fitted: dict[str, int]
    shapes: dict[str, int]
    classes: dict[str, int]
    report: Path
    fitted_rows: tuple[Comparison, ...] = ()

    @property
    def numbers(self) -> int:
        return sum(self.predicted.values()) + sum(self.fitted.values())

    @classmethod
    def of(cls, table: str, rows: list[Comparison], checks: list[Comparison], report: Path
           ) -> Outcome:
        def count(these: list[Comparison]) -> dict[str, int]:
            found = Counter(r.verdict for r in these)
            return {v: found[v] for v in VERDICTS}

        kinds = Counter(r.kind for r in rows + checks if r.verdict == DIFFERS)
        fitted = [r for r in rows if r.label == FITTED]
        return cls(table, count([r for r in rows if r.label == PREDICTED]), count(fitted),
                   count(checks), {k: kinds[k] for k in CLASSES}, report, tuple(fitted))


def _cell(value: float | None) -> str:
    return "" if value is None else f"{value:.4g}"


def _interval(low: float | None, high: float | None) -> str:
    return "" if low is None else f"{low:.4g} to {high:.4g}"


def comparison_markdown(rows: list[Comparison]) -> str:
    """The rows as a markdown table: a `fixed` column when any is fitted, a `vs same policy
    at 1 V` column when any has one."""
    fitted = any(r.label == FITTED for r in rows)
    same = any(r.same_policy is not None for r in rows)
    head = ["section", "quantity", "paper", "ours", "95 % interval", "difference"]
    head += ["vs same policy at 1 V (95 % interval)"] * same
    head += ["verdict", "class"] + ["fixed"] * fitted + ["method", "reason / note"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r.section, r.quantity, r.paper, _cell(r.ours), _interval(r.low, r.high),
                 "" if r.ours is None else f"{r.ours - float(r.paper):+.3g}"]
        if same:
            cells.append("" if r.same_policy is None else
                         f"{r.same_policy[0]:.4g} ({_interval(*r.same_policy[1:])})")
        verdict = f"**{r.verdict}**" if r.verdict == DIFFERS else r.verdict
        cells += [verdict, f"{r.kind}: {r.cause}" if r.kind else ""]
        cells += [r.fixes] * fitted
        cells += [r.method, r.reason]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _verdicts(counts: dict[str, int]) -> str:
    return (f"{counts[AGREES]} agree, {counts[UNRESOLVED]} unresolved, {counts[DIFFERS]} "
            f"differ, {counts[NOT_RUN]} not run")


def headline(o: Outcome) -> list[str]:
    """A table's counts: agreement among its predicted numbers, its fitted ones apart."""
    predicted, fitted = sum(o.predicted.values()), sum(o.fitted.values())
    classes = ", ".join(f"{k} {n}" for k, n in o.classes.items() if n) or "none"
    return [f"**{o.numbers} paper numbers: {predicted} predicted ({_verdicts(o.predicted)}); "
            f"{fitted} fitted (calibration targets, listed apart: {_verdicts(o.fitted)}).**",
            "", f"Shape checks: {sum(o.shapes.values())} ({_verdicts(o.shapes)}). "
            f"Differences by class (numbers and shape checks): {classes}."]


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def _tidy(res: Results, per_map: dict[str, list[list[dict[str, Any]]]], label: str
          ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(one row per mission, one summary per case) of the evaluation cases."""
    missions, summaries = [], []
    for key, case in res.plan.cases.items():
        for rows in per_map[key]:
            missions += [{"case": key, **row, "budget": label} for row in rows]
        summaries.append({"case": key, **summarize(case, per_map[key]), "budget": label})
    return missions, summaries


def _die_rows(res: Results, label: str) -> list[dict[str, Any]]:
    """One row per (learning run, row of its table): the on-device table's unit is the die
    (`learn` reports per-die summaries of its evaluation missions)."""
    return [{"run": key, "die": learned["report"]["die"], **row, "budget": label}
            for key, learned in res.learned.items() for row in learned["report"]["rows"]]


def write_table(table: Table, res: Results, per_map: dict[str, list[list[dict[str, Any]]]],
                out: Path, command: str) -> Outcome:
    out.mkdir(parents=True, exist_ok=True)
    label = res.budget.label
    rows = table.compare(res)
    checks = SHAPES[table.name](res) if table.name in SHAPES else []  # ablation: in its notes
    files = []
    missions, summaries = _tidy(res, per_map, label)
    if missions:
        write_csv(out / "missions.csv", missions)
        write_csv(out / "summary.csv", summaries)
        files += ["`missions.csv` (one row per mission)", "`summary.csv` (one row per case)"]
    if res.learned:
        write_csv(out / "dies.csv", _die_rows(res, label))
        files.append("`dies.csv` (one row per die, run and mode: `learn` evaluates each die "
                     "itself, so the on-device unit is the die)")
    write_csv(out / "comparison.csv", [{**r.as_row(), "budget": label} for r in rows])
    files.append("`comparison.csv` (the paper numbers below)")
    if checks:
        write_csv(out / "shapes.csv", [{**r.as_row(), "budget": label} for r in checks])
        files.append("`shapes.csv` (the shape checks)")
    figures = FIGURES[table.name](res, rows, out)
    outcome = Outcome.of(table.name, rows, checks, out / REPORT)
    lines = [f"# `{table.name}`: {table.reproduces}", ""]
    if res.budget.quick:
        lines += [f"**{label}.** Intervals this wide say little; run without `--quick` for "
                  "the paper's budget.", ""]
    else:
        lines += [f"Budget: {label}.", ""]
    lines += [f"Command: `{command}`", "", INTERVALS, "", *headline(outcome), ""]
    if res.plan.missing:
        lines += ["Policies this table needs that are not shipped (`not run` rows; put the "
                  "trained file in `policies/NAME.npz`, or pass `--policy NAME=FILE`, and "
                  "re-run):", ""]
        lines += [f"- `{name}`: `{cmd}`" for name, cmd in res.plan.missing.items()]
        lines.append("")
    predicted = [r for r in rows if r.label == PREDICTED]
    lines += ["## Predicted numbers", "", comparison_markdown(predicted)]
    fitted = [r for r in rows if r.label == FITTED]
    if fitted:
        lines += ["## Fitted numbers (calibration targets)", "",
                  "A constant was fixed to reproduce each of these (`fixed`); the difference "
                  "is the fit's residual on these missions, and they are not counted as "
                  "agreement.", "", comparison_markdown(fitted)]
    lines += ["## Shape checks", "", SHAPES_TEXT, "", comparison_markdown(checks)]
    notes = table.notes(res)
    if notes:
        lines += [notes]
    lines += ["Files: " + ", ".join(files + [f"`{p.name}`" for p in figures]) + ".", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figures]
    _write_text(out / REPORT, "\n".join(lines) + "\n")
    return outcome


def summary_lines(outcomes: list[Outcome], root: Path) -> list[str]:
    """The index's table: one line per table (the README quotes it), then the differences
    per class and table."""
    def line(name: str, o: list[Outcome], link: str) -> str:
        pred = Counter()
        fitted = Counter()
        shapes = Counter()
        for x in o:
            pred.update(x.predicted)
            fitted.update(x.fitted)
            shapes.update(x.shapes)
        return (f"| {name} | {sum(pred.values()) + sum(fitted.values())} | "
                f"{sum(fitted.values())} | {sum(pred.values())} | {pred[AGREES]} | "
                f"{pred[UNRESOLVED]} | {pred[DIFFERS]} | {pred[NOT_RUN]} | "
                f"{sum(shapes.values())} | {shapes[AGREES]} | {shapes[UNRESOLVED]} | "
                f"{shapes[DIFFERS]} | {link} |")

    lines = ["| table | paper numbers | fitted | predicted | agree | unresolved | differ | "
             "not run | shape checks | agree | unresolved | differ | report |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for o in outcomes:
        link = o.report.relative_to(root).as_posix()
        lines.append(line(o.table, [o], f"[{link}]({link})"))
    lines.append(line("all", outcomes, ""))
    lines += ["", "Differences (`differs` numbers and shape checks) by class:", "",
              "| table | " + " | ".join(CLASSES) + " |", "|---|" + "---|" * len(CLASSES)]
    for o in outcomes:
        lines.append(f"| {o.table} | " + " | ".join(str(o.classes[k]) for k in CLASSES)
                     + " |")
    lines.append("| all | " + " | ".join(str(sum(o.classes[k] for o in outcomes))
                                         for k in CLASSES) + " |")
    return lines


def fitted_lines(outcomes: list[Outcome]) -> list[str]:
    """The fitted numbers of every table with their residuals (not counted as agreement)."""
    lines = ["| table | section | quantity | paper | ours | residual | verdict | fixed |",
             "|---|---|---|---|---|---|---|---|"]
    for o in outcomes:
        lines += [f"| {o.table} | {r.section} | {r.quantity} | {r.paper} | {_cell(r.ours)} | "
                  f"{'' if r.ours is None else f'{r.ours - float(r.paper):+.3g}'} | "
                  f"{r.verdict} | {r.fixes} |" for r in o.fitted_rows]
    return lines


def wall_time_line(invocations: list[dict[str, str]]) -> str:
    """The run's wall time summed over the invocations that built the output directory."""
    total = sum(float(r["wall_time_s"]) for r in invocations)
    tasks = sum(int(r["tasks_run"]) for r in invocations)
    last = invocations[-1]
    line = (f"Wall time: {total:.0f} s ({total / 60:.1f} min), {tasks} tasks run, over "
            f"{len(invocations)} invocation{'s' * (len(invocations) > 1)} of this output "
            f"directory (invocations.csv)")
    if len(invocations) > 1:
        line += f"; the last one {float(last['wall_time_s']):.0f} s, {last['tasks_run']} tasks"
    return line + "."


def write_index(outcomes: list[Outcome], root: Path, label: str, command: str,
                invocations: list[dict[str, str]]) -> Path:
    lines = ["# The BERRY paper (DAC 2023), reproduced by berry-edge", "",
             f"{'**' + label + '.**' if label.startswith('SMOKE') else 'Budget: ' + label + '.'}",
             "", f"Command: `{command}`", "", wall_time_line(invocations), "", INTERVALS, "",
             *summary_lines(outcomes, root), "", "## Fitted numbers and their residuals", "",
             "Calibration targets: a constant of this project was fixed to reproduce each "
             "(`fixed`), so they are listed apart and not counted as agreement.", "",
             *fitted_lines(outcomes), ""]
    _write_text(root / REPORT, "\n".join(lines))
    return root / REPORT
