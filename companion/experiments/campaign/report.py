"""A campaign's outputs: ``aggregate.csv`` / ``aggregate.md`` (per cell and metric: n, mean and
the t-based 95 % interval of the mean; with a reference controller, the paired difference from
it), ``cost_vs_horizon.png`` (``plot``) and ``summary.json``."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from companion.experiments.campaign.grid import Campaign
from companion.experiments.campaign.plot import plot_cost_vs_horizon
from companion.experiments.campaign.runner import CampaignOutcome
from companion.experiments.stats import METRICS, paired_difference
from infotrack.config import UserError
from infotrack.runlog import write_output_json


def mean_interval(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and the t-based 95 % interval of the mean (NaN bounds below two values): the
    experiments' ``paired_difference`` against zero."""
    if len(values) == 0:
        return math.nan, math.nan, math.nan
    d = paired_difference(list(values), [0.0] * len(values))
    return d["mean_diff"], d["ci95"][0], d["ci95"][1]


def aggregate(
    records: Sequence[dict[str, Any]], metric: str | None = None, reference: str | None = None
) -> list[dict[str, Any]]:
    """One row per cell (scenario, controller, horizon, particles) in first-seen order: n runs
    and per metric n (runs where it is defined), mean, ci95_lo, ci95_hi. With ``reference`` (a
    controller) and ``metric``, also ``diff_n`` / ``diff_mean`` / ``diff_ci95_lo`` / ``_hi``: the
    paired difference cell - reference over the seeds both have (same scenario and particles;
    the same horizon when the reference has one), the interval from ``paired_difference``."""
    rows = _cell_rows(records)
    if reference is None or metric is None:
        return rows
    values: dict[tuple[Any, ...], dict[int, float]] = {}
    for r in records:
        v = r["metrics"].get(metric)
        if v is not None:
            key = (r["scenario"], r["controller"], r["horizon_steps"], r["particles"])
            values.setdefault(key, {})[r["seed"]] = v
    for row in rows:
        cell = (row["scenario"], row["controller"], row["horizon_steps"], row["particles"])
        ref = next(
            (
                k
                for k in values
                if k[0] == cell[0]
                and k[1] == reference
                and k[3] == cell[3]
                and k[2] in (None, cell[2])
            ),
            None,
        )
        seeds = sorted(set(values.get(cell, {})) & set(values.get(ref, {}))) if ref else []
        row["diff_n"] = len(seeds) if row["controller"] != reference else 0
        row["diff_mean"] = row["diff_ci95_lo"] = row["diff_ci95_hi"] = math.nan
        if row["diff_n"]:
            d = paired_difference([values[cell][k] for k in seeds], [values[ref][k] for k in seeds])
            row["diff_mean"] = d["mean_diff"]
            row["diff_ci95_lo"], row["diff_ci95_hi"] = d["ci95"]
    return rows


def _cell_rows(records: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    cells: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in records:
        key = (r["scenario"], r["controller"], r["horizon_steps"], r["particles"])
        cells.setdefault(key, []).append(r)
    rows = []
    for (scen, ctrl, horizon, n), recs in cells.items():
        row: dict[str, Any] = {
            "scenario": scen,
            "controller": ctrl,
            "horizon_steps": horizon,
            "particles": n,
            "runs": len(recs),
        }
        for m in METRICS:
            vals = [x["metrics"][m] for x in recs if x["metrics"].get(m) is not None]
            mean, lo, hi = mean_interval(vals)
            row[f"{m}_n"] = len(vals)
            row[f"{m}_mean"], row[f"{m}_ci95_lo"], row[f"{m}_ci95_hi"] = mean, lo, hi
        rows.append(row)
    return rows


def _num(x: Any) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return ""
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def write_csv(rows: Sequence[dict[str, Any]], path: Path) -> None:
    """The aggregate table as CSV (an undefined value is an empty field)."""
    if not rows:
        path.write_text("")
        return
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: _num(v) for k, v in row.items()})


def markdown_table(
    rows: Sequence[dict[str, Any]], metric: str | None = None, reference: str | None = None
) -> str:
    """The aggregate table as Markdown: per metric ``mean [lo, hi]`` (n when some runs lack it);
    with a reference, a last column of the paired difference of ``metric``."""
    paired = bool(rows) and "diff_n" in rows[0]
    head = ["scenario", "controller", "T", "particles", "runs", *METRICS]
    if paired:
        head.append(f"{metric} - {reference} (paired)")
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows:
        cells = [
            r["scenario"],
            r["controller"],
            "-" if r["horizon_steps"] is None else str(r["horizon_steps"]),
            str(r["particles"]),
            str(r["runs"]),
        ]
        for m in METRICS:
            if r[f"{m}_n"] == 0:
                cells.append("-")
                continue
            lo, hi = r[f"{m}_ci95_lo"], r[f"{m}_ci95_hi"]
            text = f"{r[f'{m}_mean']:.3g}"
            if math.isfinite(lo):
                text += f" [{lo:.3g}, {hi:.3g}]"
            if r[f"{m}_n"] != r["runs"]:
                text += f" (n={r[f'{m}_n']})"
            cells.append(text)
        if paired:
            cells.append(_interval_text(r["diff_mean"], r["diff_ci95_lo"], r["diff_ci95_hi"]))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _interval_text(mean: float, lo: float, hi: float) -> str:
    if not math.isfinite(mean):
        return "-"
    return f"{mean:.3g}" + (f" [{lo:.3g}, {hi:.3g}]" if math.isfinite(lo) else "")


def write_outputs(
    campaign: Campaign, outcome: CampaignOutcome, out: Path, meta: dict[str, Any]
) -> list[dict[str, Any]]:
    """aggregate.csv, aggregate.md, cost_vs_horizon.png and summary.json in ``out``."""
    from infotrack.runlog import versions

    rows = aggregate(outcome.records, campaign.metric, campaign.reference)
    try:
        write_csv(rows, out / "aggregate.csv")
        text = markdown_table(rows, campaign.metric, campaign.reference)
        (out / "aggregate.md").write_text(text)
    except OSError as exc:
        raise UserError(f"--out {out}: cannot write: {exc.strerror}") from None
    seeds = campaign.settings["seeds"]
    plot_cost_vs_horizon(
        rows,
        campaign.metric,
        out / "cost_vs_horizon.png",
        f"{campaign.name}: {campaign.metric} against horizon ({seeds} seeds per cell)",
        campaign.reference,
    )
    summary = {
        "campaign": campaign.name,
        "file": str(campaign.path),
        "settings": campaign.settings,
        "runs": len(campaign.runs),
        "finished": len(outcome.records),
        "ran_now": outcome.ran,
        "skipped": outcome.skipped,
        "failed": [{"id": i, "error": e} for i, e in outcome.failed],
        "foreign_lines": outcome.foreign,
        "pool_restarts": outcome.pool_restarts,
        "wall_s": outcome.wall_s,
        **meta,
        "versions": versions(),
        "aggregate": [
            {
                k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in row.items()
            }
            for row in rows
        ],
    }
    write_output_json(out / "summary.json", summary, "--out")
    return rows
