"""Redraw the learning curves of saved runs (``metrics.jsonl`` + ``config.json``) as PNGs.

    python benchmarks/plot_results.py benchmarks/results/pointn_h100_session1
    python benchmarks/plot_results.py RUN_DIR [RUN_DIR ...] --out benchmarks/results/curves.png

Each run directory is one panel row: success (any step, evaluation on the final goal),
distance from curriculum goal to final goal, and alpha against env steps, one line per member
and the member mean in black. Also prints a table of the final values and the env steps of
training after which each member's success reached 0.9 (runs whose ``config.json`` says
``eval_at: iteration_start`` evaluated before their row's env steps, so a row measures the agent
trained on the previous row's steps; older runs evaluated after them).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from cqm_jax.train import steps_to_success  # noqa: E402

PANELS = [("success_any", "success (final goal)"),
          ("curriculum_goal_distance", "curriculum goal to final goal"), ("alpha", "alpha")]


def load(run_dir: str):
    with open(os.path.join(run_dir, "config.json")) as f:
        cfg = json.load(f)
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return cfg, rows


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default=None, help="PNG path (default: <first run>/curves_redrawn.png)")
    args = ap.parse_args()
    fig, axes = plt.subplots(len(args.runs), len(PANELS), figsize=(4.3 * len(PANELS),
                                                                     3.2 * len(args.runs)),
                             squeeze=False)
    print("| run | member | final success | env steps to 0.9 |\n|---|---|---:|---:|")
    for r, run_dir in enumerate(args.runs):
        cfg, rows = load(run_dir)
        steps = np.array([row["env_steps"] for row in rows])
        labels = cfg["members"]
        for c, (key, title) in enumerate(PANELS):
            ax = axes[r, c]
            vals = np.array([row[key] for row in rows], dtype=float)
            for i, lab in enumerate(labels):
                ax.plot(steps, vals[:, i], lw=0.9, alpha=0.7, label=lab)
            ax.plot(steps, vals.mean(1), color="k", lw=1.8, label="mean")
            ax.set_title(f"{cfg['config']['env']}: {title}", fontsize=9)
            ax.set_xlabel("env steps per member")
            ax.grid(alpha=0.3)
        axes[r, 0].legend(fontsize=6)
        succ = np.array([row["success_any"] for row in rows], dtype=float)
        to_09 = steps_to_success(rows, len(labels), 0.9,
                                 eval_at_start=cfg.get("eval_at") == "iteration_start")
        for i, lab in enumerate(labels):
            print(f"| {os.path.basename(run_dir.rstrip('/'))} | {lab} | {succ[-1, i]:.2f} | "
                  f"{to_09['env_steps_to_success_0.9'][i]} |")
    fig.tight_layout()
    out = args.out or os.path.join(args.runs[0], "curves_redrawn.png")
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
