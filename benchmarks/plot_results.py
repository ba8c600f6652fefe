"""Redraw the learning curves of saved runs (``metrics.jsonl`` + ``config.json``) as PNGs.

    python benchmarks/plot_results.py benchmarks/results/pointn_h100_session1
    python benchmarks/plot_results.py RUN_DIR [RUN_DIR ...] --out benchmarks/results/curves.png

Each run directory is one panel row: success (any step, evaluation on the final goal),
distance from curriculum goal to final goal, and alpha against env steps, one line per member
and the member mean in black. Also prints a table of the final values and the env steps of
training after which each member's success reached 0.9, first and held (the first crossing
whose next evaluation is at 0.9 too, ``steps_to_success``; runs whose ``config.json`` says
``eval_at: iteration_start`` evaluated before their row's env steps, so a row measures the agent
trained on the previous row's steps; older runs evaluated after them).

``--by-group`` (ablation and sweep runs, members labelled ``GROUP/seedN``) draws one line per
group instead, the mean over its seeds with their range shaded: the distance from the agent to
the final goal at the end of the evaluation episodes (the paper's Fig. 9 measure) and the
end-of-episode success, and prints a table per group (the distance averaged over every row and
over the last 5, success over the last 5, env steps to 0.9 per seed, first and held).
"""

from __future__ import annotations

import argparse
import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import load_run  # noqa: E402
from cqm_jax.plots import save_png  # noqa: E402
from cqm_jax.train import steps_to_success  # noqa: E402

PANELS = [("success_any", "success (final goal)"),
          ("curriculum_goal_distance", "curriculum goal to final goal"), ("alpha", "alpha")]


def steps_to_09(cfg, rows):
    """Each member's env steps to success 0.9 (``steps_to_success``, crediting an
    ``iteration_start`` evaluation to the previous row's steps)."""
    return steps_to_success(rows, len(cfg["members"]), 0.9,
                            eval_at_start=cfg.get("eval_at") == "iteration_start")


GROUP_PANELS = [("final_distance", "agent to final goal, episode end (Fig. 9)"),
                ("success", "success at episode end")]


def groups(labels):
    """``{group: [member indices]}`` in first-seen order, a label's group being everything before
    its last ``/`` (``no_graph/seed1`` -> ``no_graph``; a label without ``/`` is its own group)."""
    out = {}
    for i, lab in enumerate(labels):
        out.setdefault(lab.rsplit("/", 1)[0], []).append(i)
    return out


def group_table(cfg, rows, last=5):
    """Per group: mean final distance over all rows and the last ``last`` rows, mean success
    over the last rows, and each seed's env steps to success 0.9, first and held (None:
    never)."""
    labels = cfg["members"]
    dist = np.array([row["final_distance"] for row in rows], dtype=float)
    succ = np.array([row["success"] for row in rows], dtype=float)
    to_09 = steps_to_09(cfg, rows)
    return {g: {"final_distance_mean": float(dist[:, idx].mean()),
                "final_distance_last": float(dist[-last:, idx].mean()),
                "success_last": float(succ[-last:, idx].mean()),
                "env_steps_to_0.9": [to_09["env_steps_to_success_0.9"][i] for i in idx],
                "env_steps_to_held_0.9": [to_09["env_steps_to_held_success_0.9"][i] for i in idx]}
            for g, idx in groups(labels).items()}


def member_lines(ax, steps, vals, labels):
    for i, lab in enumerate(labels):
        ax.plot(steps, vals[:, i], lw=0.9, alpha=0.7, label=lab)
    ax.plot(steps, vals.mean(1), color="k", lw=1.8, label="mean")


def group_lines(ax, steps, vals, labels):
    for g, idx in groups(labels).items():
        line, = ax.plot(steps, vals[:, idx].mean(1), lw=1.4, label=f"{g} ({len(idx)})")
        ax.fill_between(steps, vals[:, idx].min(1), vals[:, idx].max(1),
                        color=line.get_color(), alpha=0.15, lw=0)


def member_rows(name, cfg, rows):
    labels = cfg["members"]
    succ = np.array([row["success_any"] for row in rows], dtype=float)
    to_09 = steps_to_09(cfg, rows)
    for i, lab in enumerate(labels):
        print(f"| {name} | {lab} | {succ[-1, i]:.2f} | {to_09['env_steps_to_success_0.9'][i]} "
              f"| {to_09['env_steps_to_held_success_0.9'][i]} |")


def group_rows(name, cfg, rows):
    for g, t in group_table(cfg, rows).items():
        print(f"| {name} | {g} | {t['final_distance_mean']:.2f} | {t['final_distance_last']:.2f} "
              f"| {t['success_last']:.2f} | {', '.join(map(str, t['env_steps_to_0.9']))} "
              f"| {', '.join(map(str, t['env_steps_to_held_0.9']))} |")


VIEWS = {  # name -> panels, panel width, table header, lines, table rows, default PNG name
    "members": (PANELS, 4.3, ("| run | member | final success | env steps to 0.9 | held |\n"
                 "|---|---|---:|---:|---:|"),
                member_lines, member_rows, "curves_redrawn.png"),
    "groups": (GROUP_PANELS, 4.6, "| run | group | final distance, mean of all rows | last 5 rows "
               "| success, last 5 rows | env steps to 0.9 per seed | held |\n|---|---|---:|---:|---:|---|---|",
               group_lines, group_rows, "groups.png"),
}


def draw(runs, view, out=None):
    panels, width, header, lines, table, default = VIEWS[view]
    fig, axes = plt.subplots(len(runs), len(panels), figsize=(width * len(panels), 3.2 * len(runs)),
                             squeeze=False)
    print(header)
    for r, run_dir in enumerate(runs):
        cfg, rows = load_run(run_dir)
        steps = np.array([row["env_steps"] for row in rows])
        for c, (key, title) in enumerate(panels):
            ax = axes[r, c]
            lines(ax, steps, np.array([row[key] for row in rows], dtype=float), cfg["members"])
            ax.set_title(f"{cfg['config']['env']}: {title}", fontsize=9)
            ax.set_xlabel("env steps per member")
            ax.grid(alpha=0.3)
        axes[r, 0].legend(fontsize=6)
        table(os.path.basename(run_dir.rstrip("/")), cfg, rows)
    fig.tight_layout()
    out = out or os.path.join(runs[0], default)
    save_png(fig, out, 110)
    print(f"wrote {out}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default=None, help="PNG path (default: <first run>/curves_redrawn.png, "
                    "with --by-group <first run>/groups.png)")
    ap.add_argument("--by-group", action="store_true",
                    help="one line per member group (GROUP/seedN labels): Fig. 9's distance")
    args = ap.parse_args()
    draw(args.runs, "groups" if args.by_group else "members", args.out)


if __name__ == "__main__":
    main()
