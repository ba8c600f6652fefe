"""benchmarks/plot_results.py's grouped (ablation) view: groups by label, per-group numbers."""

import json
import os
import subprocess
import sys

import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import plot_results  # noqa: E402


def test_groups_split_labels_at_the_last_slash():
    labels = ["full/seed0", "full/seed1", "critic_lr=0.001/no_graph/seed0", "solo",
              "critic_lr=0.001/no_graph/seed1"]
    assert plot_results.groups(labels) == {"full": [0, 1], "critic_lr=0.001/no_graph": [2, 4],
                                           "solo": [3]}


def _run(tmp_path):
    """Two groups of two seeds over 6 evaluation rows; the second group never succeeds."""
    cfg = {"config": {"env": "PointNMaze"}, "eval_at": "iteration_start",
           "members": ["full/seed0", "full/seed1", "no_planning/seed0", "no_planning/seed1"]}
    rows = []
    for t in range(6):
        s = [1.0 if t >= 2 else 0.0, 1.0 if t >= 4 else 0.5, 0.0, 0.0]
        rows.append({"env_steps": 1000 * (t + 1), "success": s, "success_any": s,
                     "final_distance": [6.0 - t, 5.0 - t / 2, 7.0, 8.0],
                     "curriculum_goal_distance": [0.0] * 4, "alpha": [0.0] * 4})
    (tmp_path / "config.json").write_text(json.dumps(cfg))
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return cfg, rows


def test_group_table_means_over_seeds_and_rows(tmp_path):
    cfg, rows = _run(tmp_path)
    t = plot_results.group_table(cfg, rows, last=2)
    assert t["full"]["final_distance_mean"] == pytest.approx((21.0 + 22.5) / 12)
    assert t["full"]["final_distance_last"] == pytest.approx((2.0 + 1.0 + 3.0 + 2.5) / 4)
    assert t["full"]["success_last"] == 1.0
    # iteration-start evaluations credit the previous row's env steps
    assert t["full"]["env_steps_to_0.9"] == [2000, 4000]
    assert t["full"]["env_steps_to_held_0.9"] == [2000, 4000]
    assert t["no_planning"] == {"final_distance_mean": 7.5, "final_distance_last": 7.5,
                                "success_last": 0.0, "env_steps_to_0.9": [None, None],
                                "env_steps_to_held_0.9": [None, None]}


def test_by_group_command_draws_and_prints_every_group(tmp_path):
    _run(tmp_path)
    out = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "plot_results.py"),
                          str(tmp_path), "--by-group"], capture_output=True, text=True, check=True)
    assert "| full |" in out.stdout and "| no_planning |" in out.stdout
    assert (tmp_path / "groups.png").stat().st_size > 0


def test_figures_are_palette_pngs_close_to_the_rgb_drawing(tmp_path):
    """``plots.save_png`` writes 256-colour palette PNGs: smaller than matplotlib's own, the
    same drawing to within a level on average; ``shrink_pngs`` brings an RGBA PNG to the same
    form once and then leaves it alone."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from PIL import Image

    from cqm_jax.plots import save_png
    import shrink_pngs

    fig, ax = plt.subplots(figsize=(4, 3))
    x = np.linspace(0, 10, 200)
    for k in range(6):
        ax.plot(x, np.sin(x + k), lw=1.2, label=f"seed{k}")
    ax.scatter(x[::10], np.cos(x[::10]), c=x[::10], cmap="viridis")
    ax.legend(fontsize=6)
    rgba, pal = tmp_path / "rgba.png", tmp_path / "pal.png"
    fig.savefig(rgba, dpi=110)
    save_png(fig, str(pal), 110)
    plt.close(fig)
    with Image.open(pal) as p, Image.open(rgba) as r:
        assert p.mode == "P" and p.size == r.size
        a = np.asarray(r.convert("RGB"), np.int32)
        b = np.asarray(p.convert("RGB"), np.int32)
    err = np.abs(a - b).max(-1)
    assert err.mean() < 1.0 and np.mean(err > 16) < 0.01, (err.mean(), np.mean(err > 16))
    assert pal.stat().st_size < 0.7 * rgba.stat().st_size
    before, after = shrink_pngs.shrink(str(rgba))
    assert after < before and rgba.stat().st_size == after
    with Image.open(rgba) as r2:
        assert r2.mode == "P"
    assert shrink_pngs.shrink(str(rgba)) == (after, after)  # palette already: left alone


def test_compare_pools_runs_into_arms_and_reads_success_at_a_budget(tmp_path):
    """``--compare``: members of several runs pooled per arm; the success at a budget is each
    seed's last evaluation of an agent trained on <= the budget (iteration-start rows credit
    the previous row's steps); bad arm specs are refused naming the spec."""
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    _run(a)  # 4 members: full/seed0 reaches 1.0 from the row of 3000 (trained on 2000)
    _run(b)
    members = plot_results.arm_members([str(a), str(b)])
    assert len(members) == 8 and members[0]["name"] == "a/full/seed0"
    assert list(members[0]["trained_on"]) == [0, 1000, 2000, 3000, 4000, 5000]
    m = members[1]  # full/seed1: 0.5 until the row of 5000 (trained on 4000), then 1.0
    assert plot_results.at_budget(m, "success", 3999) == 0.5
    assert plot_results.at_budget(m, "success", 4000) == 1.0
    assert plot_results.at_budget(m, "success", -1) is None
    t = plot_results.arm_table(members[:2], budget=2500)
    assert t["seeds"] == 2 and t["env_steps_to_0.9"] == [2000, 4000]
    assert t["success_at_budget"] == [1.0, 0.5] and t["success_at_budget_mean"] == 0.75
    assert t["ended_before_budget"] == {}
    assert plot_results.arm_table(members[:1], budget=9000)["ended_before_budget"] == {
        "a/full/seed0": 6000}  # the run ended at 6000 < 9000
    assert plot_results.parse_arms(["x=r1,r2", "y=r3"]) == [("x", ["r1", "r2"]), ("y", ["r3"])]
    for bad in (["r1"], ["=r1"], ["x="], ["x=r1", "x=r2"]):
        with pytest.raises(ValueError, match="--compare"):
            plot_results.parse_arms(bad)
    out = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "plot_results.py"),
                          "--compare", f"one={a}", "--compare", f"two={a},{b}", "--budget", "2500",
                          "--out", str(tmp_path / "c.png")], capture_output=True, text=True,
                         check=True)
    assert "| one | 4 |" in out.stdout and "| two | 8 |" in out.stdout
    assert "ended before the budget" not in out.stdout
    assert (tmp_path / "c.png").stat().st_size > 0
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "plot_results.py"),
                          "--compare", "nolabel"], capture_output=True, text=True)
    assert bad.returncode == 2 and "LABEL=RUN" in bad.stderr


def test_graph_node_collapse_counts_small_graphs_after_the_first_rebuild(tmp_path):
    """``graph_node_collapse.py``: rows before the first rebuild (0 nodes everywhere) are left
    out; the share counts (row, member) graphs below the threshold; runs without
    ``graph_nodes`` give no row."""
    import graph_node_collapse as gnc
    run = tmp_path / "r"
    run.mkdir()
    rows = [[0, 0], [120, 10], [125, 124], [12, 118]]
    (run / "metrics.jsonl").write_text(
        "".join(json.dumps({"env_steps": 1000 * i, "graph_nodes": n}) + "\n"
                for i, n in enumerate(rows)))
    r = gnc.collapse_row(str(run / "metrics.jsonl"), below=40)
    assert r["run"] == "r" and r["members"] == 2 and r["rows"] == 3
    assert (r["min"], r["max"], r["median"]) == (10, 125, 119)
    assert r["share_below"] == pytest.approx(2 / 6) and r["filled_below"] is None
    (run / "metrics.jsonl").write_text("".join(
        json.dumps({"env_steps": 1, "graph_nodes": n, "landmarks_filled": [125, 90]}) + "\n"
        for n in rows))
    assert gnc.collapse_row(str(run / "metrics.jsonl"), below=40)["filled_below"] == 107.5
    (tmp_path / "none.jsonl").write_text(json.dumps({"env_steps": 1, "success": [0]}) + "\n")
    assert gnc.collapse_row(str(tmp_path / "none.jsonl"), 40) is None
    bad = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "graph_node_collapse.py"),
                          str(run / "metrics.jsonl"), "--below", "0"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--below" in bad.stderr
