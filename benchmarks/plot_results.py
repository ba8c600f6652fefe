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

``--compare LABEL=RUN[,RUN...]`` (repeated: one per arm) pools the members of several runs into
one arm, e.g. the -Viz env's one-seed device calls against the state env's 4-seed run, and
draws every arm on shared axes against the env steps each evaluated agent was trained on: the
distance from the agent to the final goal at the episode's end and success_any, each seed thin,
the arm's mean thick where all its seeds have a row. ``--budget N`` prints each arm's success
(at the episode's end, and any step) of the agents trained on at most N env steps, the last
evaluation of each seed at or before it; with ``--out`` for the PNG (``compare.png`` in the
first run's folder otherwise):

    python benchmarks/plot_results.py --compare state=benchmarks/results/pointspiral_h200_session34 \
      --compare viz=RUN_A,RUN_B --budget 120000 --out /tmp/compare.png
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


def parse_arms(specs: list[str]) -> list[tuple[str, list[str]]]:
    """``["LABEL=RUN[,RUN...]", ...]`` -> ``[(label, [run, ...]), ...]``; ``ValueError`` naming
    the spec when it has no label or no run, or repeats a label."""
    arms, seen = [], set()
    for spec in specs:
        label, eq, runs = spec.partition("=")
        dirs = [d for d in runs.split(",") if d]
        if not eq or not label or not dirs:
            raise ValueError(f"--compare: expected LABEL=RUN[,RUN...], got {spec!r}")
        if label in seen:
            raise ValueError(f"--compare: the label {label!r} is given twice")
        seen.add(label)
        arms.append((label, dirs))
    return arms


def arm_members(dirs: list[str]) -> list[dict]:
    """Every member of the runs, each ``{name, trained_on, run_steps, final_distance, success,
    success_any, to_09, held_09}``: ``trained_on[i]`` the env steps the agent of row ``i`` was
    trained on (an ``iteration_start`` evaluation measures the previous row's count);
    ``run_steps`` the env steps its run ended at."""
    out = []
    for run_dir in dirs:
        cfg, rows = load_run(run_dir)
        at_start = cfg.get("eval_at") == "iteration_start"
        steps = [int(r["env_steps"]) for r in rows]
        trained = np.array([0] + steps[:-1] if at_start else steps)
        to_09 = steps_to_09(cfg, rows)
        for i, lab in enumerate(cfg["members"]):
            out.append(dict(
                name=f"{os.path.basename(run_dir.rstrip('/'))}/{lab}", trained_on=trained,
                run_steps=steps[-1],
                **{k: np.array([r[k][i] for r in rows], dtype=float)
                   for k in ("final_distance", "success", "success_any")},
                to_09=to_09["env_steps_to_success_0.9"][i],
                held_09=to_09["env_steps_to_held_success_0.9"][i]))
    return out


def at_budget(member: dict, key: str, budget: int) -> float | None:
    """The member's ``key`` at its last evaluation of an agent trained on <= ``budget`` env
    steps (None when it has none)."""
    ok = np.nonzero(member["trained_on"] <= budget)[0]
    return float(member[key][ok[-1]]) if len(ok) else None


def arm_table(members: list[dict], budget: int | None) -> dict:
    """An arm's seeds, their env steps to 0.9 (first, held), and with a budget each seed's
    success / success_any at it and their means (None where a seed has no evaluation by then),
    and ``ended_before_budget``: ``{seed: env steps}`` for the seeds whose run stopped short of
    the budget (their value at the budget is that of their last row)."""
    t = {"seeds": len(members), "env_steps_to_0.9": [m["to_09"] for m in members],
         "env_steps_to_held_0.9": [m["held_09"] for m in members]}
    if budget is not None:
        for key in ("success", "success_any"):
            vals = [at_budget(m, key, budget) for m in members]
            t[f"{key}_at_budget"] = vals
            t[f"{key}_at_budget_mean"] = (None if any(v is None for v in vals)
                                          else float(np.mean(vals)))
        t["ended_before_budget"] = {m["name"]: int(m["run_steps"]) for m in members
                                    if m["run_steps"] < budget}
    return t


def compare(arms: list[tuple[str, list[str]]], budget: int | None = None, out: str | None = None):
    keys = [("final_distance", "agent to final goal, episode end"), ("success_any", "success (any step)")]
    fig, axes = plt.subplots(1, len(keys), figsize=(5.2 * len(keys), 3.6), squeeze=False)
    tables, short = {}, {}
    print("| arm | seeds | env steps to 0.9 per seed | held | success at budget (end / any), "
          "per seed | mean |\n|---|---:|---|---|---|---|")
    for label, dirs in arms:
        members = arm_members(dirs)
        t = tables[label] = arm_table(members, budget)
        for c, (key, title) in enumerate(keys):
            ax = axes[0, c]
            color = None
            for m in members:
                line, = ax.plot(m["trained_on"], m[key], lw=0.7, alpha=0.45, color=color)
                color = line.get_color()
            n = min(len(m["trained_on"]) for m in members)
            grid = members[0]["trained_on"][:n]
            if all(np.array_equal(m["trained_on"][:n], grid) for m in members):
                ax.plot(grid, np.mean([m[key][:n] for m in members], 0), lw=2.0, color=color,
                        label=f"{label} ({len(members)})")
            else:  # seeds on other env-step grids: no mean, the label on the first seed's line
                ax.lines[-len(members)].set_label(f"{label} ({len(members)}, no mean: grids differ)")
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("env steps the evaluated agent was trained on, per seed")
            ax.grid(alpha=0.3)
        fmt = (lambda v: "-" if v is None else f"{v:.2f}")
        per = ("-" if budget is None else ", ".join(
            f"{fmt(a)} / {fmt(b)}" for a, b in zip(t["success_at_budget"], t["success_any_at_budget"])))
        mean = ("-" if budget is None else
                f"{fmt(t['success_at_budget_mean'])} / {fmt(t['success_any_at_budget_mean'])}")
        print(f"| {label} | {t['seeds']} | {', '.join(map(str, t['env_steps_to_0.9']))} "
              f"| {', '.join(map(str, t['env_steps_to_held_0.9']))} | {per} | {mean} |")
        short.update(t.get("ended_before_budget", {}))
    if budget is not None:
        for ax in axes[0]:
            ax.axvline(budget, color="0.5", ls=":", lw=1)
        print(f"budget: agents trained on <= {budget} env steps (the last evaluation of each seed by then)")
        if short:
            print("runs that ended before the budget (their last row stands in): "
                  + ", ".join(f"{k} at {v}" for k, v in short.items()))
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    out = out or os.path.join(arms[0][1][0], "compare.png")
    save_png(fig, out, 110)
    print(f"wrote {out}")
    return tables


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("runs", nargs="*")
    ap.add_argument("--out", default=None, help="PNG path (default: <first run>/curves_redrawn.png, "
                    "with --by-group <first run>/groups.png, with --compare <first run>/compare.png)")
    ap.add_argument("--by-group", action="store_true",
                    help="one line per member group (GROUP/seedN labels): Fig. 9's distance")
    ap.add_argument("--compare", action="append", default=[], metavar="LABEL=RUN[,RUN...]",
                    help="pool these runs' members into one arm (repeat for each arm)")
    ap.add_argument("--budget", type=int, default=None,
                    help="with --compare: each arm's success of agents trained on <= N env steps")
    args = ap.parse_args()
    if args.compare:
        if args.runs or args.by_group:
            ap.error("--compare takes its runs in its LABEL=RUN,... values, without --by-group")
        if args.budget is not None and args.budget <= 0:
            ap.error(f"--budget: expected a positive env-step count, got {args.budget}")
        try:
            compare(parse_arms(args.compare), args.budget, args.out)
        except ValueError as e:
            ap.error(str(e))
        return
    if args.budget is not None:
        ap.error("--budget goes with --compare")
    if not args.runs:
        ap.error("give run directories, or --compare LABEL=RUN[,RUN...]")
    draw(args.runs, "groups" if args.by_group else "members", args.out)


if __name__ == "__main__":
    main()
