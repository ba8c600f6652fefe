"""Landmark graph: Floyd-Warshall vs scipy, farthest-point vs a numpy reference, edge rule,
masks, and plan_path on hand-made graphs (incl. the unreachable-goal fallback)."""
import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path

from cqm_jax import graph as G


def euclid(a, b):
    return jnp.linalg.norm(a[..., :2] - b[..., :2], axis=-1)


def pairwise(a, b):
    return euclid(a[:, None, :], b[None, :, :])


def random_graphs(rng, batch, n):
    w = rng.uniform(0.1, 5.0, (batch, n, n))
    keep = rng.uniform(size=(batch, n, n)) < 0.25
    keep[:, : n // 2, n // 2:] = False  # block structure: second half never reached from first
    keep[0, :, 3] = False  # node 3 of graph 0 has no incoming edge at all
    w = np.where(keep, w, np.inf)
    for b in range(batch):
        np.fill_diagonal(w[b], np.inf)
    return w


def scipy_path(pred, i, j):
    path = [j]
    while path[-1] != i:
        path.append(pred[i, path[-1]])
    return path[::-1]


def test_floyd_warshall_matches_scipy():
    rng = np.random.default_rng(0)
    n, batch = 14, 6
    w = random_graphs(rng, batch, n)
    geo, nh = jax.jit(jax.vmap(G.floyd_warshall))(jnp.asarray(w, jnp.float32))
    geo, nh = np.asarray(geo), np.asarray(nh)
    n_unreach = 0
    for b in range(batch):
        ref, pred = shortest_path(np.where(np.isfinite(w[b]), w[b], 0.0), method="FW",
                                  directed=True, return_predecessors=True)
        np.testing.assert_allclose(geo[b], ref, rtol=1e-5)
        for i in range(n):
            assert nh[b, i, i] == i
            for j in range(n):
                if not np.isfinite(ref[i, j]):
                    assert nh[b, i, j] == -1
                    n_unreach += 1
                    continue
                path = [i]
                while path[-1] != j and len(path) <= n:
                    path.append(nh[b, path[-1], j])
                assert path == scipy_path(pred, i, j)
                np.testing.assert_allclose(sum(w[b, p, q] for p, q in zip(path[:-1], path[1:])),
                                           ref[i, j], rtol=1e-5)
    assert n_unreach > batch * (n // 2) ** 2  # the disconnected parts were exercised


def fps_reference(dist, mask, n_select, min_sep=0.0):
    dl = np.where(mask, np.inf, -np.inf)
    out = []
    for _ in range(n_select):
        far = int(np.argmax(dl))
        if not dl[far] > min_sep:
            break
        out.append(far)
        dl = np.minimum(dl, np.maximum(dist[far], 0.0))
        dl[far] = -np.inf
    return out


@pytest.mark.parametrize("n_select,min_sep", [(8, 0.0), (25, 0.0), (25, 0.9)])
def test_farthest_point_matches_reference(n_select, min_sep):
    rng = np.random.default_rng(n_select)
    m = 20
    dist = rng.uniform(0.0, 3.0, (m, m))  # directed: not symmetric
    mask = rng.uniform(size=m) < 0.8
    fps = jax.jit(G.farthest_point_sample, static_argnums=2)
    idx, sel = fps(jnp.asarray(dist), jnp.asarray(mask), n_select, min_sep)
    ref = fps_reference(dist, mask, n_select, min_sep)
    assert np.asarray(sel).sum() == len(ref)
    assert list(np.asarray(idx)[np.asarray(sel)]) == ref
    assert np.all(mask[np.asarray(idx)[np.asarray(sel)]])
    if n_select > mask.sum() and min_sep == 0.0:
        assert len(ref) == mask.sum()


def build(cands, mask, cutoff, max_nodes, codes=None):
    return G.build_graph(cands, mask, pairwise, max_nodes, cutoff, cand_codes=codes)


build_jit = jax.jit(build, static_argnums=3)


def test_build_graph_edges_masks_and_geodesics():
    rng = np.random.default_rng(3)
    m = 24
    cands = np.concatenate([rng.uniform(-5, 5, (m, 2)), rng.normal(size=(m, 2))], 1)
    mask = np.ones(m, bool)
    mask[[2, 7, 11]] = False
    g = build_jit(jnp.asarray(cands, jnp.float32), jnp.asarray(mask), 2.0, 30)
    nm = np.asarray(g.node_mask)
    assert nm.sum() == mask.sum()  # capacity 30 > 21 valid: all kept, rest masked
    codes = np.asarray(g.node_code)[nm]
    assert sorted(codes) == list(np.flatnonzero(mask))  # no masked candidate became a node
    assert np.all(np.asarray(g.node_code)[~nm] == -1)
    nodes = np.asarray(g.nodes)[nm]
    np.testing.assert_allclose(nodes, cands[codes], rtol=1e-6)
    d = np.linalg.norm(nodes[:, None, :2] - nodes[None, :, :2], axis=-1)
    np.fill_diagonal(d, np.inf)
    ref_edge = (d < 2.0) | (d < 1.2 * d.min(1, keepdims=True))
    ed = np.asarray(g.edge_dist)
    assert np.all(np.isinf(ed[~nm])) and np.all(np.isinf(ed[:, ~nm]))
    np.testing.assert_array_equal(np.isfinite(ed[np.ix_(nm, nm)]), ref_edge)
    ref = shortest_path(np.where(ref_edge, d, 0.0), directed=True)
    np.testing.assert_allclose(np.asarray(g.geodesic)[np.ix_(nm, nm)], ref, rtol=1e-5)


def test_build_graph_sparsifies_and_dedups_codes(monkeypatch):
    # 40 candidates on 8 codes (5 copies each); like a learned critic, d(x -> x) = 0.5 > 0,
    # so only the code identity can tell the copies apart
    rng = np.random.default_rng(4)
    base = rng.uniform(-6, 6, (8, 4))
    codes = np.repeat(np.arange(8), 5)
    offset = lambda a, b: pairwise(a, b) + 0.5
    g = jax.jit(lambda c, k: G.build_graph(c, jnp.ones(40, bool), offset, 30, 3.0, cand_codes=k))(
        jnp.asarray(base[codes], jnp.float32), jnp.asarray(codes))
    nm = np.asarray(g.node_mask)
    assert nm.sum() == 8 and sorted(np.asarray(g.node_code)[nm]) == list(range(8))
    # capacity binding: 40 distinct candidates, 10 nodes, no code dedup
    cands = rng.uniform(-6, 6, (40, 4))
    g = build_jit(jnp.asarray(cands, jnp.float32), jnp.ones(40, bool), 3.0, 10)
    d = np.linalg.norm(cands[:, None, :2] - cands[None, :, :2], axis=-1)
    assert list(np.asarray(g.node_code)) == fps_reference(d, np.ones(40, bool), 10)
    # many candidates: rows on demand instead of the dense matrix, same selection and graph
    monkeypatch.setattr(G, "DENSE_FPS_MAX", 8)
    g_rows = jax.jit(build, static_argnums=3)(jnp.asarray(cands, jnp.float32), jnp.ones(40, bool),
                                              3.0, 10)
    np.testing.assert_array_equal(g_rows.node_code, g.node_code)
    np.testing.assert_allclose(g_rows.geodesic, g.geodesic, rtol=1e-6)


def test_build_graph_min_separation_keeps_candidates_a_saturated_critic_reads_at_zero():
    """A critic whose Q >= 0 on most pairs reads TemporalDist 0 between distinct landmarks (the
    clamp): farthest-point sampling's default stop (``min_separation`` 0) then keeps only the
    candidates read apart; a negative ``min_separation`` keeps every one up to the capacity."""
    rng = np.random.default_rng(5)
    cands = jnp.asarray(rng.uniform(-6, 6, (12, 4)), jnp.float32)
    far = np.zeros((12, 12), np.float32)
    far[0, 1] = far[1, 0] = 4.0  # only candidates 0 and 1 are read apart
    saturated = lambda a, b: jnp.asarray(far)[: a.shape[0], : b.shape[0]]
    build_sep = jax.jit(lambda sep: G.build_graph(cands, jnp.ones(12, bool), saturated, 12, 3.0,
                                                  cand_codes=jnp.arange(12), min_separation=sep))
    assert int(build_sep(0.0).node_mask.sum()) == 2
    g = build_sep(-1.0)
    assert int(g.node_mask.sum()) == 12 and sorted(np.asarray(g.node_code)) == list(range(12))
    assert int(build_sep(5.0).node_mask.sum()) == 1  # a real separation binds earlier


# hand-made chain: nodes at x = 0, 2, 4, 6, 8; neighbours linked (cutoff 2.5)
CHAIN = np.array([[x, 0.0, 0.0] for x in (0, 2, 4, 6, 8)], np.float32)


def chain_graph(xs=(0, 2, 4, 6, 8), capacity=7):
    cands = np.zeros((capacity, 3), np.float32)
    cands[: len(xs), 0] = xs
    mask = np.arange(capacity) < len(xs)
    return build_jit(jnp.asarray(cands), jnp.asarray(mask), 2.5, capacity)


@jax.jit
def plan5(g, start, goal):
    return G.plan_path(g, start, goal, euclid, 5)


def test_plan_path_chain_truncation_direct_and_ablation():
    g = chain_graph()
    start, goal = jnp.array([-0.5, 0, 0.0]), jnp.array([8.5, 0, 0.0])
    p = jax.jit(lambda g, s, t: G.plan_path(g, s, t, euclid, 8))(g, start, goal)
    assert int(p.count) == 6 and bool(p.reachable)
    np.testing.assert_allclose(np.asarray(p.waypoints)[:5, 0], [0, 2, 4, 6, 8])
    np.testing.assert_allclose(np.asarray(p.waypoints)[5:], np.tile(goal, (3, 1)))
    np.testing.assert_allclose(np.asarray(p.budgets), [0.5, 2, 2, 2, 2, 0.5, 0, 0], rtol=1e-5)
    np.testing.assert_allclose(float(p.geodesic_length), 9.0, rtol=1e-5)
    # capacity 5: the first 4 nodes then the goal, budget from the last kept node
    p = plan5(g, start, goal)
    assert int(p.count) == 5
    np.testing.assert_allclose(np.asarray(p.waypoints)[:, 0], [0, 2, 4, 6, 8.5])
    np.testing.assert_allclose(np.asarray(p.budgets), [0.5, 2, 2, 2, 2.5], rtol=1e-5)
    # direct edge beats the detour through node 0
    near = jnp.array([-0.5, 0.5, 0.0])
    p = plan5(g, start, near)
    assert int(p.count) == 1 and bool(p.reachable)
    np.testing.assert_allclose(np.asarray(p.waypoints), np.tile(near, (5, 1)))
    np.testing.assert_allclose(float(p.budgets[0]), 0.5, rtol=1e-5)
    # "without planning": the goal alone, same geodesic length
    p = jax.jit(lambda g, s, t: G.plan_path(g, s, t, euclid, 5, planning=False))(g, start, goal)
    assert int(p.count) == 1 and bool(p.reachable)
    np.testing.assert_allclose(np.asarray(p.waypoints)[0], goal)
    np.testing.assert_allclose(float(p.geodesic_length), 9.0, rtol=1e-5)


def test_plan_path_unreachable_goal_falls_back_to_nearest_reachable_node():
    g = chain_graph(xs=(0, 2, 10, 12))  # two components: {0, 2} and {10, 12}
    start, goal = jnp.array([-0.5, 0, 0.0]), jnp.array([12.5, 0, 0.0])
    p = plan5(g, start, goal)
    assert not bool(p.reachable) and int(p.count) == 3
    np.testing.assert_allclose(np.asarray(p.waypoints)[:3, 0], [0, 2, 12.5])
    np.testing.assert_allclose(np.asarray(p.budgets)[:3], [0.5, 2, 10.5], rtol=1e-5)
    np.testing.assert_allclose(float(p.geodesic_length), 13.0, rtol=1e-5)
    # batched over envs: one start on each side of the gap
    starts = jnp.array([[-0.5, 0, 0.0], [9.5, 0, 0.0]])
    pb = jax.jit(jax.vmap(lambda s: G.plan_path(g, s, goal, euclid, 5)))(starts)
    np.testing.assert_array_equal(np.asarray(pb.reachable), [False, True])
    np.testing.assert_array_equal(np.asarray(pb.count), [3, 3])
    np.testing.assert_allclose(np.asarray(pb.waypoints)[1, :3, 0], [10, 12, 12.5])
    # an empty graph: the start links straight to the goal
    e = plan5(G.empty_graph(7, 3), start, goal)
    assert int(e.count) == 1 and bool(e.reachable)
    np.testing.assert_allclose(float(e.budgets[0]), 13.0, rtol=1e-5)


def test_geodesic_from_start_and_no_graph_ablation():
    g = chain_graph(xs=(0, 2, 4, 10))
    start = jnp.array([-0.5, 0.0, 0.0])
    geo = np.asarray(jax.jit(lambda g, s: G.geodesic_from_start(g, s, euclid))(g, start))
    direct = np.asarray(G.geodesic_from_start(g, start, euclid, use_graph=False))
    nm = np.asarray(g.node_mask)
    order = np.argsort(np.asarray(g.nodes)[nm, 0])  # slots follow selection order, not x
    np.testing.assert_allclose(geo[nm][order], [0.5, 2.5, 4.5, np.inf], rtol=1e-5)
    np.testing.assert_allclose(direct[nm][order], [0.5, 2.5, 4.5, 10.5], rtol=1e-5)
    assert np.all(np.isinf(geo[~nm])) and np.all(np.isinf(direct[~nm]))  # x=10 cut off


def test_ablation_switches_traced_match_the_static_paths():
    """``use_graph`` and ``planning`` as traced 0/1 arguments (one trace for both values, and
    vmapped over members) give exactly what the Python bools give."""
    g = chain_graph(xs=(0, 2, 4, 10))
    start, goal = jnp.array([-0.5, 0.0, 0.0]), jnp.array([4.5, 0.0, 0.0])

    def both(use_graph, planning):
        return (G.geodesic_from_start(g, start, euclid, use_graph),
                G.plan_path(g, start, goal, euclid, 5, planning))

    traced = jax.jit(chex.assert_max_traces(both, n=1))
    for on in (True, False):
        geo, plan = traced(jnp.float32(on), jnp.float32(on))
        ref_geo, ref_plan = both(on, on)  # the Python-bool (static) path
        np.testing.assert_array_equal(np.asarray(geo), np.asarray(ref_geo))
        chex.assert_trees_all_equal(plan, ref_plan)
    (geo1, plan1), (geo0, plan0) = both(True, True), both(False, False)
    assert int(plan1.count) == 4 and int(plan0.count) == 1  # 0 -> 2 -> 4 -> goal; goal alone
    np.testing.assert_array_equal(np.asarray(plan0.waypoints[0]), np.asarray(goal))
    assert bool(plan0.reachable) and float(plan0.geodesic_length) == float(plan1.geodesic_length)
    assert np.isinf(np.asarray(geo1)).sum() == np.isinf(np.asarray(geo0)).sum() + 1  # x=10
    # vmapped over members with different switch values, as in the trainer
    geo, plan = jax.jit(jax.vmap(both))(jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0]))
    np.testing.assert_array_equal(np.asarray(geo), np.stack([geo1, geo0]))
    np.testing.assert_array_equal(np.asarray(plan.count), [1, 4])


def test_cutoff_is_traced_and_vmaps_over_a_sweep():
    cands = jnp.asarray(CHAIN)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def sweep(cutoffs):
        return jax.vmap(lambda c: G.build_graph(cands, jnp.ones(5, bool), pairwise, 5, c))(cutoffs)

    g1 = sweep(jnp.array([2.5, 4.5]))
    g2 = sweep(jnp.array([6.5, 8.5]))  # new values, no retrace
    n_edges = [int(np.isfinite(np.asarray(g.edge_dist[i])).sum()) for g in (g1, g2) for i in (0, 1)]
    assert n_edges == [8, 14, 18, 20]  # |x_i - x_j| in {2, 4, 6, 8}: 8, 6, 4, 2 ordered pairs


def short_by_one(a, b):
    """A critic that reads a step short (TemporalDist's n - 1) of 0.9 (|dx| - 1) + 1 steps."""
    return jnp.maximum(0.9 * (jnp.abs(a[..., 0] - b[..., 0]) - 1.0), 0.0)


def test_hop_cost_counts_steps_so_routes_stop_chaining_free_hops():
    """Nodes 1.5 apart at x = 0..6, every pair linked (cutoff 10), a distance that reads a hop
    as 0.45 and its steps as 1.45: at hop cost 0 the route through all five nodes (6 x 0.45)
    beats the direct edge (7.2), at hop cost 1 every extra hop costs 0.1 more steps and the
    direct edge wins. Traced, one trace for both values."""
    cands = np.zeros((6, 3), np.float32)
    cands[:5, 0] = 1.5 * np.arange(5)
    mask = jnp.asarray(np.arange(6) < 5)
    start, goal = jnp.array([-1.5, 0, 0]), jnp.array([7.5, 0, 0])
    pair = lambda a, b: short_by_one(a[:, None], b[None])

    @jax.jit
    @chex.assert_max_traces(n=1)
    def run(hop):
        g = G.build_graph(jnp.asarray(cands), mask, pair, 6, 10.0, hop_cost=hop)
        return (g, G.geodesic_from_start(g, start, short_by_one, 1.0, hop),
                G.geodesic_from_start(g, start, short_by_one, 0.0, hop),
                G.plan_path(g, start, goal, short_by_one, 8, 1.0, hop))

    g0, geo0, direct0, p0 = run(jnp.float32(0.0))
    g1, geo1, direct1, p1 = run(jnp.float32(1.0))
    nm = np.asarray(g0.node_mask)
    x = np.asarray(g0.nodes)[nm, 0]
    d = np.maximum(0.9 * (np.abs(x[:, None] - x[None]) - 1.0), 0.0)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_array_equal(np.asarray(g1.edge_dist), np.asarray(g0.edge_dist))  # d kept
    for g, hop in ((g0, 0.0), (g1, 1.0)):  # scipy on d + hop (0 would mean "no edge" there)
        ref = shortest_path(np.where(np.isfinite(d), d + hop + 1e-9, 0.0), directed=True)
        np.testing.assert_allclose(np.asarray(g.geodesic)[np.ix_(nm, nm)], ref, atol=1e-6)
    to_x = lambda v: np.asarray(v)[nm][np.argsort(x)]
    k = np.arange(1, 6)  # nodes from the start: |dx| = 1.5 k
    np.testing.assert_allclose(to_x(geo0), 0.45 * k, rtol=1e-5)  # the chain of 0.45 hops
    np.testing.assert_allclose(to_x(geo1), 0.9 * 1.5 * k + 0.1, rtol=1e-5)  # direct, in steps
    np.testing.assert_allclose(to_x(direct1), to_x(direct0) + 1.0, rtol=1e-5)
    assert int(p0.count) == 6  # all five nodes then the goal
    np.testing.assert_allclose(np.asarray(p0.waypoints)[:5, 0], 1.5 * np.arange(5))
    np.testing.assert_allclose(float(p0.geodesic_length), 6 * 0.45, rtol=1e-5)
    assert int(p1.count) == 1 and bool(p1.reachable)  # the goal alone
    np.testing.assert_allclose(float(p1.geodesic_length), 0.9 * 8 + 1.0, rtol=1e-5)
    np.testing.assert_allclose(float(p1.budgets[0]), 0.9 * 8, rtol=1e-5)  # d, not d + 1


def test_image_shaped_landmarks_keep_shape_and_dtype():
    def img_dist(a, b):  # brightness of pixel (0, 0) as a 1-d position
        return jnp.abs(a[..., 0, 0, 0].astype(jnp.float32) - b[..., 0, 0, 0].astype(jnp.float32))

    shade = jnp.array([0, 10, 20, 30], jnp.uint8)
    imgs = jnp.broadcast_to(shade[:, None, None, None], (4, 4, 4, 3))

    @jax.jit
    def run(imgs, start, goal):
        pair = lambda a, b: img_dist(a[:, None], b[None, :])
        g = G.build_graph(imgs, jnp.ones(4, bool), pair, 6, 12.0)
        return g, G.plan_path(g, start, goal, img_dist, 4)

    g, p = run(imgs, imgs[0], imgs[3])
    assert g.nodes.shape == (6, 4, 4, 3) and g.nodes.dtype == jnp.uint8
    assert p.waypoints.shape == (4, 4, 4, 3) and p.waypoints.dtype == jnp.uint8
    assert int(p.count) == 4  # start(0) -> 0 -> 10 -> 20 -> goal(30)
    np.testing.assert_array_equal(np.asarray(p.waypoints)[:, 0, 0, 0], [0, 10, 20, 30])


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="dist"):
        G.floyd_warshall(jnp.zeros((3, 4)))
    with pytest.raises(ValueError, match="n_select"):
        G.farthest_point_sample(jnp.zeros((3, 3)), jnp.ones(3, bool), 0)
    with pytest.raises(ValueError, match="max_waypoints"):
        G.plan_path(G.empty_graph(4, 3), jnp.zeros(3), jnp.zeros(3), euclid, 0)
