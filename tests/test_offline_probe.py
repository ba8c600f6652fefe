"""benchmarks/offline_probe.py: the offline goal-reaching / distance probe runs end to end on
the tiny configs, its rows hold what its table prints, and bad flags are refused."""

import json
import os
import sys

import numpy as np
import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import offline_probe  # noqa: E402

SMALL = ["--episodes", "4", "--updates", "20", "--chunk", "10", "--eval-every", "10",
         "--eval-goals", "16", "--cross-pairs", "32", "--graph-nodes", "8", "--top-k", "3"]


# the image probe in the slow run, both cameras (38 s a case alone on this CPU, session 45;
# the top-down one 67 s of the default run's two workers in session 51, whose default run had
# reached its 15-minute budget); the default run keeps the state case, policy phase included
@pytest.mark.parametrize("extra", [["--preset", "tiny", "--policy-updates", "20",
                                    "--policy-rounds", "2"],
                                   pytest.param(["--preset", "tiny-viz"], marks=pytest.mark.slow),
                                   pytest.param(["--preset", "tiny-viz", "--camera", "topdown",
                                                 "--env-kw", "fov_deg=100"],
                                                marks=pytest.mark.slow)])
def test_probe_rows(extra, tmp_path):
    out = tmp_path / "probe.json"
    rows = offline_probe.main(SMALL + extra + ["--out", str(out)])
    if "--policy-updates" in extra:  # the state case runs the policy phase too
        assert [(r["updates"], r["phase"]) for r in rows] == [
            (0, "random"), (10, "random"), (20, "random"), (30, "policy"), (40, "policy")]
        for r in rows[3:]:
            assert r["policy_episodes"] == 2 * 2  # a chunk between evaluations: 2 rounds of 2 envs
            assert 0.0 <= r["policy_stay"] <= 1.0
        assert rows[-1]["median_td_by_gap"] != rows[2]["median_td_by_gap"]
    saved = json.loads(out.read_text())
    assert saved["rows"] == json.loads(json.dumps(rows))
    rows = rows[:3]  # the first phase's evaluations, as the other cases have
    assert [r["updates"] for r in rows] == [0, 10, 20]
    if "topdown" in extra:
        assert "mode='topdown'" in saved["camera"]
    elif "tiny-viz" in extra:
        assert "mode='ego'" in saved["camera"] and "fov_deg=90.0" in saved["camera"]
    for r in rows:
        assert 0.0 <= r["success"] <= r["success_any"] <= 1.0
        assert sum(b["n"] for b in r["bins"]) == 16  # every goal falls in one bin
        assert r["final_distance"] >= 0.0 and r["start_distance"] > 0.0
        td = np.array(list(r["median_td_by_gap"].values()))
        assert len(td) >= 4 and np.all(td >= 0.0)
    # the goals and the pairs are drawn once: the same at every evaluation
    assert len({r["start_distance"] for r in rows}) <= 3
    assert rows[0]["bins"][0]["lo"] == 0.0
    # training moved something: the graph critic's distances differ after updates
    assert rows[0]["median_td_by_gap"] != rows[-1]["median_td_by_gap"]
    assert "graph_critic_loss" in rows[-1] and "critic_loss" in rows[-1]
    # the maze check: per gap for the within-episode pairs, one set for the cross pairs
    for r in rows:
        mc = r["maze_check"]
        assert len(mc["within_ratio"]) == len(r["median_td_by_gap"]) == len(mc["within_count"])
        cr = mc["cross"]
        assert sum(b["n"] for b in cr["median_td_by_geodesic"]) <= 32
        assert 0 <= cr["walled_count"] <= cr["count"] <= 32
        if cr["count"]:
            assert cr["ratio"] > 0.0 and 0.0 <= cr["below"] <= 1.0
    assert rows[0]["maze_check"]["cross"] != rows[-1]["maze_check"]["cross"]
    for r in rows:
        gc = r["graph_check"]
        for hop in ("hop0", "hop1"):
            assert 1 <= gc[hop]["reachable"] <= 8 and gc[hop]["edges"] <= 8 * 7
            assert gc[hop]["top_k_maze_geodesic"] <= gc["ideal_top_k_maze_geodesic"] + 1e-6
        # the same edges either way; hop cost 1 adds at least one step to every geodesic
        assert gc["hop0"]["edges"] == gc["hop1"]["edges"]
        assert gc["hop1"]["max_geodesic"] >= gc["hop0"]["max_geodesic"] + 1.0 - 1e-5


def test_graph_check_reads_geodesics_in_the_candidates_order():
    # points on a line, distance |a - b|: on the complete graph every geodesic from the start
    # at 0 is |x|; the farthest-point order puts the nodes in another order than the
    # candidates, which to_candidate_order undoes
    import jax.numpy as jnp
    from cqm_jax import graph as graph_lib

    x = jnp.asarray([[3.0], [-1.0], [0.5], [7.0], [-4.0], [2.0]])
    pair = lambda a, b: jnp.abs(a[:, None, 0] - b[None, :, 0])
    dist = lambda a, b: jnp.abs(a[..., 0] - b[..., 0])
    g = graph_lib.build_graph(x, jnp.ones(6, bool), pair, max_nodes=6, cutoff=100.0)
    assert not np.array_equal(np.asarray(g.node_code), np.arange(6))  # reordered
    geo = graph_lib.geodesic_from_start(g, jnp.zeros(1), dist)
    back = np.asarray(offline_probe.to_candidate_order(g, geo))
    np.testing.assert_allclose(back, np.abs(np.asarray(x[:, 0])), atol=1e-6)
    # a graph of fewer nodes than candidates leaves the others at inf
    g3 = graph_lib.build_graph(x, jnp.ones(6, bool), pair, max_nodes=6, cutoff=100.0)
    g3 = g3.replace(node_mask=g3.node_mask.at[0].set(False))
    back3 = np.asarray(offline_probe.to_candidate_order(g3, geo))
    assert np.isinf(back3[int(g.node_code[0])]) and np.isfinite(back3).sum() == 5


def test_cross_episode_pairs_come_from_two_episodes():
    rng = np.random.default_rng(3)
    ce, ct = offline_probe.cross_episode_pairs(rng, 5, 7, 4000)
    assert ce.shape == ct.shape == (2, 4000)
    assert np.all(ce[0] != ce[1])
    assert ce.min() == 0 and ce.max() == 4 and ct.min() == 0 and ct.max() == 7
    # the second episode is uniform over the other four
    counts = np.bincount((ce[1] - ce[0]) % 5, minlength=5)
    assert counts[0] == 0 and counts[1:].min() > 900
    with pytest.raises(ValueError, match=">= 2 stored episodes, got 1"):
        offline_probe.cross_episode_pairs(rng, 1, 7, 4)


def test_probe_refuses_bad_flags():
    with pytest.raises(ValueError, match="--updates .*multiples of --chunk"):
        offline_probe.main(["--preset", "tiny", "--updates", "25", "--chunk", "10"])
    with pytest.raises(ValueError, match="--eval-goals must be > 0"):
        offline_probe.main(["--preset", "tiny", "--eval-goals", "0"])
    with pytest.raises(ValueError, match="--episodes 400: the buffer holds 20 episodes"):
        offline_probe.main(["--preset", "tiny", "--episodes", "400"])
    with pytest.raises(ValueError, match="--policy-updates 15 must be|--policy-updates \\(15\\)"):
        offline_probe.main(["--preset", "tiny", "--policy-updates", "15", "--chunk", "10",
                            "--updates", "10", "--eval-every", "10"])
    with pytest.raises(ValueError, match="16 random and 20 policy episodes, the buffer holds 20"):
        offline_probe.main(["--preset", "tiny", "--episodes", "16", "--updates", "10",
                            "--chunk", "10", "--eval-every", "10", "--policy-updates", "50",
                            "--policy-rounds", "2"])
    with pytest.raises(ValueError, match="--policy-rounds must be >= 0, got -1"):
        offline_probe.main(["--preset", "tiny", "--policy-rounds", "-1"])


def test_probe_topdown_camera_needs_an_image_env():
    with pytest.raises(ValueError, match="--camera / --env-kw: 'PointNMaze' is not an image env"):
        offline_probe.main(["--preset", "tiny", "--camera", "topdown"])
    with pytest.raises(ValueError, match="--env-kw: name must be one of"):
        offline_probe.main(["--preset", "tiny-viz", "--env-kw", "zoom=2"])
    with pytest.raises(ValueError, match="--env-kw: fov_deg needs a number, got 'fov_deg=wide'"):
        offline_probe.main(["--preset", "tiny-viz", "--env-kw", "fov_deg=wide"])


def test_spearman_averages_tied_ranks():
    # the probe's gaps repeat (64 pairs per gap); distances grow with the gap, with noise
    # inside each gap: tied gaps share their average rank (64k + 32.5 for the k-th gap), so
    # rho is the correlation of the distances' ranks with those, not with ranks given to the
    # ties in arbitrary order (what sessions before 42 did, which read it low)
    rng = np.random.default_rng(0)
    gaps = np.repeat([1, 2, 4, 8], 64).astype(float)
    perm = rng.permutation(gaps.size)
    gaps = gaps[perm]
    d = gaps + rng.uniform(0.0, 0.5, gaps.size)
    rank_d = np.argsort(np.argsort(d)).astype(float)  # no ties in d
    avg_rank_gap = np.searchsorted([1, 2, 4, 8], gaps) * 64 + 31.5  # 0-based ranks
    expect = np.corrcoef(rank_d, avg_rank_gap)[0, 1]
    assert offline_probe.spearman(d, gaps) == pytest.approx(expect)
    arbitrary = np.corrcoef(rank_d, np.argsort(np.argsort(gaps)))[0, 1]
    assert arbitrary < expect - 0.01  # the old ranking reads lower on the same data
    assert offline_probe.spearman(-d, gaps) == pytest.approx(-expect)
