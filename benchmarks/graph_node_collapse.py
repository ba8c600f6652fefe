"""How often a run's landmark graph came out of a rebuild with few nodes (from metrics.jsonl).

    python benchmarks/graph_node_collapse.py benchmarks/results/*/metrics.jsonl --below 40

One row per run: members, rows after the first rebuild (``graph_nodes`` > 0 in any member),
the nodes' min / median / max over those rows and members, the share of (row, member)
values below ``--below``, and for image runs that log it (session 49 on) the median
``landmarks_filled`` (the rebuild's candidates) of those small graphs. Farthest-point sampling
stopped when the farthest candidate left was read within ``landmark_min_separation`` (0, the
default until session 50; -1 since, no stop) of a node, and TemporalDist is clamped at 0 where
the graph critic's Q >= 0, so a critic that is optimistic about most pairs left a graph of a
few nodes out of ~125 decoded codes (session 49). Runs without ``graph_nodes`` are skipped.
"""
from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import read_metrics  # noqa: E402


def collapse_row(path: str, below: int) -> dict | None:
    """``{run, members, rows, min, median, max, share_below, filled_below}`` for one
    metrics.jsonl, or None when it has no ``graph_nodes`` rows after a first rebuild.
    ``filled_below``: the median ``landmarks_filled`` (image runs from session 49 on: the
    rebuild's candidates) over the values below ``below``; None without it or such values."""
    vals, filled = [], []
    for row in read_metrics(path):
        nodes = row.get("graph_nodes")
        if nodes is not None and np.any(np.asarray(nodes, float) > 0):
            vals.append(np.asarray(nodes, float))
            filled.append(np.asarray(row.get("landmarks_filled", np.full(len(nodes), np.nan)),
                                     float))
    if not vals:
        return None
    a, f = np.stack(vals), np.stack(filled)
    low = (a < below) & np.isfinite(f)
    return dict(run=os.path.basename(os.path.dirname(os.path.abspath(path))), members=a.shape[1],
                rows=a.shape[0], min=float(a.min()), median=float(np.median(a)),
                max=float(a.max()), share_below=float(np.mean(a < below)),
                filled_below=float(np.median(f[low])) if low.any() else None)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("metrics", nargs="+", help="metrics.jsonl files (or metrics.jsonl.gz)")
    ap.add_argument("--below", type=int, default=40, help="a graph of fewer nodes counts")
    args = ap.parse_args()
    if args.below < 1:
        ap.error(f"--below: expected a positive node count, got {args.below}")
    print(f"| run | members | rows | nodes min | median | max | share < {args.below} "
          "| their landmarks_filled (median) |\n|---|---:|---:|---:|---:|---:|---:|---:|")
    for path in args.metrics:
        r = collapse_row(path, args.below)
        if r is not None:
            print(f"| {r['run']} | {r['members']} | {r['rows']} | {r['min']:.0f} | "
                  f"{r['median']:.0f} | {r['max']:.0f} | {r['share_below']:.2f} | "
                  + ("-" if r["filled_below"] is None else f"{r['filled_below']:.0f}") + " |")


if __name__ == "__main__":
    main()
