"""benchmarks/inspect_run.py's graph summary: edges, cutoff share, components and sinks; the
critic's readings against the maze (buffer pairs, node pairs)."""

import os
import sys

import numpy as np

from cqm_jax.graph import floyd_warshall

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import inspect_run  # noqa: E402


def _floyd(ed):
    return np.asarray(floyd_warshall(np.asarray(ed, np.float32))[0])


def test_graph_structure_finds_components_and_sinks():
    inf = np.inf
    # nodes 0 <-> 1 (a cycle), 1 -> 2, 2 <-> 3 (a cycle no edge leaves), node 4 alone,
    # slot 5 empty (its edges must be ignored)
    ed = np.full((6, 6), inf)
    ed[0, 1], ed[1, 0], ed[1, 2], ed[2, 3], ed[3, 2] = 2.0, 3.0, 9.0, 4.0, 12.0
    ed[5, 0] = ed[0, 5] = 1.0
    mask = np.array([1, 1, 1, 1, 1, 0], bool)
    out = inspect_run.graph_structure(ed, _floyd(np.where(mask[:, None] & mask[None], ed, inf)),
                                      mask, cutoff=5.0)
    assert out["edges"] == 5
    assert out["edges_under_cutoff"] == 3 / 5
    assert out["median_edge_d"] == 4.0
    assert out["components"] == 3  # {0, 1}, {2, 3}, {4}
    assert out["largest_component"] == 2
    assert out["sink_components"] == 2  # {2, 3} and the isolated {4}; {0, 1} leads to 2


def test_graph_structure_of_a_strongly_connected_graph():
    ed = np.array([[np.inf, 1.0, np.inf], [np.inf, np.inf, 1.0], [1.0, np.inf, np.inf]])
    out = inspect_run.graph_structure(ed, _floyd(ed), np.ones(3, bool), cutoff=0.5)
    assert (out["components"], out["largest_component"], out["sink_components"]) == (1, 3, 1)
    assert out["edges_under_cutoff"] == 0.0


def test_recut_values_are_checked_before_anything_loads(tmp_path):
    import subprocess
    for bad in ("7,abc", "7,-3"):
        r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "inspect_run.py"),
                            str(tmp_path / "no_run"), "--recut", bad],
                           capture_output=True, text=True)
        assert r.returncode == 2 and "--recut" in r.stderr and bad in r.stderr, r.stderr


def test_buffer_pairs_are_k_apart_in_recent_filled_episodes():
    import jax
    # 10 slots of 6-step episodes (7 observations); obs[e, t] = (e, t). Ring buffer: 12
    # episodes written, so slots 0-1 hold the newest (insert_pos 2), and with n_recent 4 the
    # pairs come from slots 1, 0, 9, 8.
    e, t = np.meshgrid(np.arange(10), np.arange(7), indexing="ij")
    obs = np.stack([e, t], -1).astype(np.float32)
    a, b = inspect_run.buffer_pairs(obs, 10, 2, 3, jax.random.key(0), n_pairs=400, n_recent=4)
    a, b = np.asarray(a), np.asarray(b)
    assert np.all(a[:, 0] == b[:, 0]) and np.all(b[:, 1] - a[:, 1] == 3)
    assert set(a[:, 0].astype(int)) == {0, 1, 8, 9}
    assert set(a[:, 1].astype(int)) == {0, 1, 2, 3}  # t + 3 <= 6
    # a buffer filling up (size 3, insert_pos 3): only slots 0-2
    a, _ = inspect_run.buffer_pairs(obs, 3, 3, 6, jax.random.key(1), n_pairs=200, n_recent=64)
    assert set(np.asarray(a)[:, 0].astype(int)) == {0, 1, 2} and np.all(np.asarray(a)[:, 1] == 0)


def test_episode_excursions_take_the_farthest_point_of_each_valid_episode():
    import jax.numpy as jnp
    # 4 slots of 3-step episodes; slot e walks e units in x at its second step and comes back
    obs = np.zeros((4, 4, 2), np.float32)
    for e in range(4):
        obs[e, 1, 0] = e
        obs[e, :, 1] = 5.0  # an offset that the start subtracts
    xy = lambda o: o[..., :2]
    # all four filled: farthest 0, 1, 2, 3 -> median 1.5
    assert float(inspect_run.episode_excursions(xy, obs, 4, jnp.arange(4), True)) == 1.5
    # size 2: only slots 0 and 1 count -> median 0.5
    assert float(inspect_run.episode_excursions(xy, obs, 2, jnp.arange(4), True)) == 0.5
    # nothing valid: NaN
    assert np.isnan(float(inspect_run.episode_excursions(xy, obs, 4, jnp.arange(4), False)))


def test_geodesic_check_sets_readings_against_the_way_round_the_wall():
    """PointNMaze, start to goal: the way round the wall is 2 hypot(6.4, 1.6) + 4.8 = 17.99
    (the chord is 8). A reading of 34 is above the bound (d + 1) / (17.99 - 0.5) >= 1, one of 5
    (what the chord would allow) below it; a pair 0.3 apart does not count (under goal radius
    + 1). Along the open corridor x = 8 the way is the chord, 4: readings 2, 2.5, 9 give
    ratios 3/3.5, 1, 10/3.5."""
    import envs_mjx

    spec = envs_mjx.make("PointNMaze").spec
    way = 2 * np.hypot(6.4, 1.6) + 4.8
    xy = np.array([[[[0.0, 0.0], [0.0, 8.0]], [[0.0, 0.0], [0.0, 8.0]], [[0.0, 0.0], [0.3, 0.0]]],
                   [[[8.0, 0.0], [8.0, 4.0]], [[8.0, 0.0], [8.0, 4.0]], [[8.0, 0.0], [8.0, 4.0]]]])
    d = np.array([[34.0, 5.0, 0.0], [2.0, 2.5, 9.0]])
    out = inspect_run.geodesic_check(d, xy, spec, goal_radius=0.5, radius=0.4)
    assert out["count"] == [2, 3]
    np.testing.assert_allclose(out["geodesic"], [way, 4.0])
    np.testing.assert_allclose(out["ratio"], [np.median([35 / (way - 0.5), 6 / (way - 0.5)]),
                                              3.5 / 3.5])
    np.testing.assert_allclose(out["below"], [0.5, 1 / 3])


def test_node_pair_check_reads_every_ordered_pair_of_live_nodes_against_the_maze():
    """PointNMaze nodes at the start, beyond the wall, and two on the open corridor x = 8;
    slot 4 is masked (its readings must not count). 12 ordered pairs, all farther apart than
    goal radius + 1. A critic reading twice the geodesic is above the bound everywhere and
    orders the pairs as the maze does (rank correlation 1); one reading 100 - geodesic orders
    them the other way; a constant reading has no rank correlation (NaN)."""
    import envs_mjx
    from envs_mjx import maze as maze_lib

    spec = envs_mjx.make("PointNMaze").spec
    xy = np.array([[0.0, 0.0], [0.0, 8.0], [8.0, 0.0], [8.0, 4.0], [0.3, 0.0]])
    mask = np.array([True, True, True, True, False])
    geo = maze_lib.free_space_geodesic(spec, np.repeat(xy, 5, 0), np.tile(xy, (5, 1)),
                                       0.4).reshape(5, 5)
    live = mask[:, None] & mask[None] & ~np.eye(5, dtype=bool)
    d = np.where(live, 2.0 * geo, 0.0)
    d[4, :] = d[:, 4] = 1000.0  # the masked slot
    out = inspect_run.node_pair_check(d, xy, mask, spec, goal_radius=0.5, radius=0.4)
    assert out["count"] == 12
    np.testing.assert_allclose(out["geodesic"], np.median(geo[live]))
    np.testing.assert_allclose(out["ratio"], np.median((2 * geo[live] + 1) / (geo[live] - 0.5)))
    assert out["below"] == 0.0 and out["rank_corr"] > 0.999
    # half the geodesic minus one: below the bound at every pair
    low = inspect_run.node_pair_check(np.where(live, geo / 2 - 1, 0.0), xy, mask, spec, 0.5, 0.4)
    assert low["below"] == 1.0 and low["ratio"] < 1.0
    rev = inspect_run.node_pair_check(np.where(live, 100.0 - geo, 0.0), xy, mask, spec, 0.5, 0.4)
    assert rev["rank_corr"] < -0.9
    flat = inspect_run.node_pair_check(np.full((5, 5), 3.0), xy, mask, spec, 0.5, 0.4)
    assert np.isnan(flat["rank_corr"]) and flat["count"] == 12
    empty = inspect_run.node_pair_check(d, xy, np.array([True] + [False] * 4), spec, 0.5, 0.4)
    assert empty["count"] == 0 and np.isnan(empty["ratio"]) and np.isnan(empty["rank_corr"])


def test_rank_corr_is_spearman_over_finite_entries():
    a = np.array([1.0, 2.0, 3.0, 4.0, np.inf, 9.0])
    assert inspect_run.rank_corr(a, np.array([10.0, 20.0, 25.0, 100.0, 1.0, np.nan])) > 0.999
    assert inspect_run.rank_corr(a, -a) < -0.999
    # ties share their mean rank: ranks (1.5, 1.5, 3) against (1, 2, 3)
    np.testing.assert_allclose(inspect_run.rank_corr([0.0, 0.0, 5.0], [1.0, 2.0, 3.0]),
                               np.corrcoef([1.5, 1.5, 3.0], [1.0, 2.0, 3.0])[0, 1])
    assert np.isnan(inspect_run.rank_corr([1.0, 1.0, 1.0], [1.0, 2.0, 3.0]))
    assert np.isnan(inspect_run.rank_corr([1.0, 2.0], [1.0, 2.0]))


def test_dropped_landmarks_counts_the_filled_codes_the_graph_left_out():
    # 5 codes: 0, 1, 3 filled and in the graph (node slots hold codes 3, 0 and 1; slot 2 is
    # empty), 2 filled but left out (0.5 from the node of code 0), 4 empty
    filled = np.array([True, True, True, True, False])
    xy = np.array([[0.0, 0.0], [9.0, 9.0], [0.5, 0.0], [4.0, 0.0], [50.0, 50.0]])
    node_code = np.array([3, 0, -1, 1])
    node_mask = np.array([True, True, False, True])
    out, dropped = inspect_run.dropped_landmarks(filled, xy, node_code, node_mask, far=2.0)
    assert dropped.tolist() == [False, False, True, False, False]
    assert out["landmarks_filled"] == 4 and out["landmarks_dropped"] == 1
    assert out["dropped_to_node_median"] == out["dropped_to_node_max"] == 0.5
    assert out["dropped_far"] == 0
    # slot 3 (code 1) masked too: code 1 is left out, hypot(9, 9) from node (0, 0) and
    # hypot(5, 9) from node (4, 0), so more than 2 from every node
    out, dropped = inspect_run.dropped_landmarks(filled, xy, node_code, np.array([1, 1, 0, 0], bool))
    assert dropped.tolist() == [False, True, True, False, False]
    assert out["dropped_far"] == 1
    assert np.isclose(out["dropped_to_node_max"], np.hypot(5.0, 9.0))
