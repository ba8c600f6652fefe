"""A saved run's metrics rows averaged over bins of env steps, per member, as a markdown table.

    python benchmarks/bin_metrics.py RUN_DIR                      # 100k bins, the ant columns
    python benchmarks/bin_metrics.py RUN_DIR --bin 50000 --metrics train_success,entropy

Reads ``RUN_DIR/metrics.jsonl`` (one row per logged chunk: ``env_steps`` and per-member
lists) and ``RUN_DIR/config.json`` (the member labels). A row belongs to the bin of its
``env_steps`` (bin ``[k * bin, (k + 1) * bin)``, the last one ending at the run's last row).
Rows of the random-action phase (``random_phase`` 1 for a member) are left out of that
member's means, unless ``--keep-random``; a bin with no row left prints ``-``. The default
columns are the ones the ant sessions' tables used: training success at the last step and at
any step, the share reached already at the start, the x-y distance to the goal at the start
and end of training episodes, the curriculum goal's distance to the final goal, the policy
entropy, and evaluation success.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from benchmarks.results_io import load_run  # noqa: E402

DEFAULT_METRICS = ("train_success", "train_success_any", "train_start_success",
                   "train_start_distance", "train_final_distance", "curriculum_goal_distance",
                   "entropy", "success")


def load_rows(run_dir: str) -> tuple[list[str], list[dict]]:
    """(member labels, metrics rows) of a run directory (``results_io.load_run``)."""
    cfg, rows = load_run(run_dir)
    if not rows:
        raise ValueError(f"run_dir: {run_dir!r} has no metrics rows")
    return list(cfg["members"]), rows


def bin_table(labels: list[str], rows: list[dict], bin_size: int, metrics, keep_random=False):
    """[(bin start, bin end, member index, {metric: mean or None})] in bin, member order."""
    if bin_size <= 0:
        raise ValueError(f"bin: must be positive, got {bin_size!r}")
    missing = sorted(set(metrics) - set(rows[0]))
    if missing:
        raise ValueError(f"metrics: {missing} are not in the run's rows; it has "
                         f"{sorted(k for k in rows[0] if k != 'env_steps')}")
    last = max(int(r["env_steps"]) for r in rows)
    bins: dict[int, list[dict]] = {}
    for r in rows:
        bins.setdefault(int(r["env_steps"]) // bin_size, []).append(r)
    out = []
    for k in sorted(bins):
        start, end = k * bin_size, min((k + 1) * bin_size, last)
        for i in range(len(labels)):
            kept = [r for r in bins[k]
                    if keep_random or not float(r.get("random_phase", [0.0] * len(labels))[i])]
            means = {}
            for name in metrics:
                vals = [float(r[name][i]) for r in kept if math.isfinite(float(r[name][i]))]
                means[name] = sum(vals) / len(vals) if vals else None
            out.append((start, end, i, means))
    return out


def _steps(n: int) -> str:
    return f"{n // 1000}k" if n >= 1000 and (n % 1000 == 0 or n >= 10_000) else str(n)


def markdown(labels, table, metrics) -> str:
    head = "| env steps | member | " + " | ".join(metrics) + " |"
    lines = [head, "|---|---|" + "---:|" * len(metrics)]
    for start, end, i, means in table:
        cells = ["-" if means[m] is None else f"{means[m]:.2f}" for m in metrics]
        lines.append(f"| {_steps(start)}-{_steps(end)} | {labels[i]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir")
    ap.add_argument("--bin", type=int, default=100_000, help="env steps per bin (per member)")
    ap.add_argument("--metrics", default=",".join(DEFAULT_METRICS),
                    help="comma-separated metric names of metrics.jsonl")
    ap.add_argument("--keep-random", action="store_true",
                    help="keep the random-action phase's rows in the means")
    args = ap.parse_args(argv)
    metrics = [m for m in args.metrics.split(",") if m]
    if not metrics:
        raise ValueError("metrics: no metric names given")
    labels, rows = load_rows(args.run_dir)
    print(markdown(labels, bin_table(labels, rows, args.bin, metrics, args.keep_random), metrics))


if __name__ == "__main__":
    main()
