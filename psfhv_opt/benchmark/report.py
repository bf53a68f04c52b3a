"""The benchmark's outputs: a table (Markdown and CSV), JSON and a figure.

:func:`summarise` gives, per controller and cycle kind, the runs, how many went through,
the dead ends (stopped where DP is feasible) and errors, and the median and largest gap
to DP at equal final SOC [%]; :func:`write_report` writes ``benchmark.csv``,
``benchmark.md``, ``benchmark.json`` and ``benchmark.png`` into a folder.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["summarise", "table_markdown", "write_report", "figure"]


def _finite(values) -> list[float]:
    return [float(v) for v in values if v is not None and math.isfinite(float(v))]


def _median(values: list[float]) -> float:
    if not values:
        return math.nan
    ordered = sorted(values)
    mid = len(ordered) // 2
    return ordered[mid] if len(ordered) % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])


def summarise(rows: list[dict]) -> list[dict]:
    """Per (controller, cycle kind) and per controller over all cycles ("all")."""
    out = []
    for controller in dict.fromkeys(r["controller"] for r in rows):
        mine = [r for r in rows if r["controller"] == controller]
        for kind in [*dict.fromkeys(r["cycle_kind"] for r in mine), "all"]:
            part = [r for r in mine if kind == "all" or r["cycle_kind"] == kind]
            gaps = _finite(r["gap_to_dp_pct"] for r in part)
            entry = {
                "controller": controller,
                "cycle_kind": kind,
                "runs": len(part),
                "ok": sum(r["verdict"] == "ok" for r in part),
                "dead_ends": sum(r["verdict"] == "dead_end" for r in part),
                "infeasible_for_dp_too": sum(r["verdict"] == "infeasible_for_dp_too" for r in part),
                "errors": sum(r["verdict"] == "error" for r in part),
                "gap_median_pct": _median(gaps),
                "gap_max_pct": max(gaps) if gaps else math.nan,
            }
            if any("oracle_bounds" in r for r in part):
                checked = [r["oracle_bounds"] for r in part if r.get("oracle_bounds") is not None]
                entry["oracle_bounds"] = f"{sum(checked)}/{len(checked)}"
            out.append(entry)
    return out


def _cell(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return format(value, spec)


def table_markdown(rows: list[dict]) -> str:
    """One line per row, then the summary; numbers in the units of the column names."""
    lines = [
        "| controller | design | cycle | verdict | fuel [g] | SOC end | SOC min / mean / max "
        "| equal SOC [g] | DP [g] | gap to DP | wall [s] | stop |",
        "|---|---|---|---|---:|---:|---|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        soc = " / ".join(_cell(r.get(k), ".3f") for k in ("soc_min", "soc_mean", "soc_max"))
        stop = "" if r["verdict"] == "ok" else (r.get("message") or "").replace("|", "/")
        lines.append(
            f"| {r['controller']} | {r['design']} | {r['cycle']} | {r['verdict']} | "
            f"{_cell(r.get('fuel_g'), '.1f')} | {_cell(r.get('soc_final'), '.3f')} | {soc} | "
            f"{_cell(r.get('fuel_equal_soc_g'), '.1f')} | {_cell(r.get('dp_fuel_g'), '.1f')} | "
            f"{_cell(r.get('gap_to_dp_pct'), '+.2f')} % | {_cell(r.get('wall_s'), '.1f')} | "
            f"{stop} |"
        )
    lines += [
        "",
        "| controller | cycles | runs | ok | dead ends | DP infeasible too | errors "
        "| gap median | gap max |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for s in summarise(rows):
        lines.append(
            f"| {s['controller']} | {s['cycle_kind']} | {s['runs']} | {s['ok']} | "
            f"{s['dead_ends']} | {s['infeasible_for_dp_too']} | {s['errors']} | "
            f"{_cell(s['gap_median_pct'], '+.2f')} % | "
            f"{_cell(s['gap_max_pct'], '+.2f')} % |"
        )
    return "\n".join(lines) + "\n"


def figure(rows: list[dict], path: str | Path) -> Path:
    """Gap to DP per cycle (each controller's runs; a cross where it stopped) and the SOC
    range per cycle (min to max, the mean marked)."""
    import matplotlib.pyplot as plt

    cycles = list(dict.fromkeys(r["cycle"] for r in rows))
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    fig, (ax_gap, ax_soc) = plt.subplots(1, 2, figsize=(11, 0.35 * len(cycles) + 2.0), sharey=True)
    width = 0.8 / max(len(controllers), 1)
    for j, name in enumerate(controllers):
        for i, cycle in enumerate(cycles):
            mine = [r for r in rows if r["controller"] == name and r["cycle"] == cycle]
            y = i - 0.4 + width * (j + 0.5)
            gaps = _finite(r["gap_to_dp_pct"] for r in mine)
            if gaps:
                ax_gap.plot(
                    gaps, [y] * len(gaps), "o", color=f"C{j}", ms=4, label=name if i == 0 else None
                )
            if any(r["verdict"] in ("dead_end", "error") for r in mine):
                ax_gap.plot([0.0], [y], "x", color=f"C{j}", ms=8)
            for r in mine:
                lo, mean, hi = (r.get(k) for k in ("soc_min", "soc_mean", "soc_max"))
                if lo is not None and math.isfinite(lo):
                    ax_soc.plot([lo, hi], [y, y], "-", color=f"C{j}", lw=2)
                    ax_soc.plot([mean], [y], "|", color="k", ms=8)
    ax_gap.axvline(0.0, color="0.5", lw=0.8)
    ax_gap.set_yticks(range(len(cycles)), cycles)
    ax_gap.invert_yaxis()
    ax_gap.set_xlabel("gap to DP at equal final SOC [%] (x: stopped where DP is feasible)")
    ax_soc.set_xlabel("flywheel SOC [-]: min to max, | mean")
    ax_soc.set_xlim(0.0, 1.0)
    if controllers:
        ax_gap.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(rows: list[dict], out: str | Path, meta: dict | None = None) -> list[Path]:
    """Write the table (``benchmark.md``, ``benchmark.csv``), ``benchmark.json`` (rows,
    summary and ``meta``) and ``benchmark.png`` into ``out``; returns the paths."""
    import pandas as pd

    from psfhv_opt.result import json_safe

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        out / "benchmark.md",
        out / "benchmark.csv",
        out / "benchmark.json",
        out / "benchmark.png",
    ]
    paths[0].write_text(table_markdown(rows))
    pd.DataFrame(rows).to_csv(paths[1], index=False)
    payload = {"meta": meta or {}, "summary": summarise(rows), "rows": rows}
    paths[2].write_text(json.dumps(json_safe(payload), indent=2, allow_nan=False))
    figure(rows, paths[3])
    return paths
