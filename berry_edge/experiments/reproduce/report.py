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

from berry_edge.experiments.evaluate import summarize
from berry_edge.experiments.reproduce.figures import FIGURES
from berry_edge.experiments.reproduce.stats import AGREES, DIFFERS, NOT_RUN, Comparison
from berry_edge.experiments.reproduce.tables import Results, Table
from berry_edge.runio import atomic_path, write_csv

REPORT = "report.md"
INTERVALS = ("95 % intervals are percentile bootstraps (1,000 resamples, seeded) over fault "
             "maps (over dies for the on-device table), the same resampled maps for every "
             "case of the table, so differences between cases are paired. Verdict: `agrees` "
             "when the paper's value, give or take its last printed digit, lies in our "
             "interval; model numbers (no sampling error) agree within the stated tolerance.")


@dataclass(frozen=True)
class Outcome:
    """One table's verdict counts, for the index."""

    table: str
    counts: dict[str, int]
    report: Path

    @property
    def numbers(self) -> int:
        return sum(self.counts.values())


def _cell(value: float | None) -> str:
    return "" if value is None else f"{value:.4g}"


def comparison_markdown(rows: list[Comparison]) -> str:
    lines = ["| section | quantity | paper | ours | 95 % interval | difference | verdict | "
             "method | reason / note |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ci = "" if r.low is None else f"{r.low:.4g} to {r.high:.4g}"
        diff = "" if r.ours is None else f"{r.ours - float(r.paper):+.3g}"
        verdict = f"**{r.verdict}**" if r.verdict == DIFFERS else r.verdict
        lines.append(f"| {r.section} | {r.quantity} | {r.paper} | {_cell(r.ours)} | {ci} | "
                     f"{diff} | {verdict} | {r.method} | {r.reason} |")
    return "\n".join(lines) + "\n"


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
    files.append("`comparison.csv` (the table below)")
    figures = FIGURES[table.name](res, rows, out)
    counts = Counter(r.verdict for r in rows)
    lines = [f"# `{table.name}`: {table.reproduces}", ""]
    if res.budget.quick:
        lines += [f"**{label}.** Intervals this wide say little; run without `--quick` for "
                  "the paper's budget.", ""]
    else:
        lines += [f"Budget: {label}.", ""]
    lines += [f"Command: `{command}`", "", INTERVALS, "",
              f"**{len(rows)} paper numbers: {counts[AGREES]} agree, {counts[DIFFERS]} differ, "
              f"{counts[NOT_RUN]} not run.**", ""]
    if res.plan.missing:
        lines += ["Policies this table needs that are not shipped (`not run` rows; put the "
                  "trained file in `policies/NAME.npz`, or pass `--policy NAME=FILE`, and "
                  "re-run):", ""]
        lines += [f"- `{name}`: `{cmd}`" for name, cmd in res.plan.missing.items()]
        lines.append("")
    lines += [comparison_markdown(rows)]
    notes = table.notes(res)
    if notes:
        lines += [notes]
    lines += ["Files: " + ", ".join(files + [f"`{p.name}`" for p in figures]) + ".", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figures]
    _write_text(out / REPORT, "\n".join(lines) + "\n")
    return Outcome(table.name, {v: counts[v] for v in (AGREES, DIFFERS, NOT_RUN)}, out / REPORT)


def summary_lines(outcomes: list[Outcome], root: Path) -> list[str]:
    """The index's table: one line per table (the README quotes it)."""
    lines = ["| table | paper numbers | agree | differ | not run | report |",
             "|---|---|---|---|---|---|"]
    for o in outcomes:
        link = o.report.relative_to(root).as_posix()
        lines.append(f"| {o.table} | {o.numbers} | {o.counts[AGREES]} | {o.counts[DIFFERS]} | "
                     f"{o.counts[NOT_RUN]} | [{link}]({link}) |")
    total = Counter()
    for o in outcomes:
        total.update(o.counts)
    lines.append(f"| all | {sum(total.values())} | {total[AGREES]} | {total[DIFFERS]} | "
                 f"{total[NOT_RUN]} | |")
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
             *summary_lines(outcomes, root), ""]
    _write_text(root / REPORT, "\n".join(lines))
    return root / REPORT
