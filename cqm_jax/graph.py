"""Landmark graph over the quantised goal space (paper Sec. 4.2, Alg. 2, Eq. 3 and 4).

Everything is fixed-capacity with masks: a graph holds ``max_nodes`` slots, ``node_mask`` says
which are real. Distances are *directed* temporal distances ``d(a -> b)`` (Eq. 3: steps to reach
``b`` starting from ``a``) everywhere: the matrix convention is ``dist[i, j] = d(i -> j)``.

Two distance callables come from the agent (its graph critic):
- ``pairwise_dist_fn(a (Na, obs), b (Nb, obs)) -> (Na, Nb)``, ``[i, j] = d(a_i -> b_j)``;
- ``dist_fn(a (..., obs), b (..., obs)) -> (...)``, elementwise over equal leading shapes
  (this module broadcasts its arguments explicitly before calling it).
NaN distances are treated as "no edge" (inf); negative ones are clamped to 0.
``obs`` may be a trailing image shape (the vision envs' stored observations): nodes and
waypoints keep the candidates' shape and dtype.
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

EDGE_RATIO = 1.2  # edge i -> j also when d(i -> j) < 1.2 * min_k d(i -> k) (DHRL's rule)
DENSE_FPS_MAX = 512  # up to this many candidates, sparsify on the full (M, M) distance matrix


@struct.dataclass
class GraphState:
    nodes: jax.Array  # (N, *obs_shape) landmark observations (images keep their shape/dtype)
    node_mask: jax.Array  # (N,) bool
    node_code: jax.Array  # (N,) int32 VQ code of each node, -1 for empty slots
    edge_dist: jax.Array  # (N, N) d(i -> j) on edges, inf elsewhere (diagonal inf)
    row_min: jax.Array  # (N,) min_{k != i} d(i -> k) over valid nodes (edge rule of Sec. 4.2)
    geodesic: jax.Array  # (N, N) TemporalDist^G (Eq. 4), inf when unreachable
    next_hop: jax.Array  # (N, N) int32 node after i on a shortest path to j, -1 unreachable
    cutoff: jax.Array  # () edge cutoff used to build the graph (traced)


@struct.dataclass
class Plan:
    waypoints: jax.Array  # (W, obs) path nodes, then the goal; padded with the goal
    budgets: jax.Array  # (W,) TemporalDist(w_{i-1} -> w_i), w_0 = start; 0 past the end
    count: jax.Array  # () int32 number of used entries (>= 1, the last one is the goal)
    reachable: jax.Array  # () bool the goal itself is reachable through the graph
    geodesic_length: jax.Array  # () total temporal distance of the planned route
    node_idx: jax.Array = None  # (W,) int32 graph node of each waypoint, -1 for goal entries


def _clean(d: jax.Array) -> jax.Array:
    return jnp.where(jnp.isnan(d), jnp.inf, jnp.maximum(d, 0.0))


def floyd_warshall(dist: jax.Array) -> tuple[jax.Array, jax.Array]:
    """All-pairs shortest paths (Eq. 4) with a next-hop matrix.

    Args:
      dist: (N, N) edge lengths, ``inf`` where there is no edge; the diagonal is treated as 0.
    Returns:
      geodesic (N, N) and next_hop (N, N) int32: the node after ``i`` on a shortest path to
      ``j``; ``next_hop[i, i] = i``; -1 when ``j`` is unreachable from ``i``.
    Jittable; vmap it for a batch of graphs (one per seed).
    """
    if dist.ndim != 2 or dist.shape[0] != dist.shape[1]:
        raise ValueError(f"dist must be square (N, N), got shape {dist.shape}")
    n = dist.shape[0]
    eye = jnp.eye(n, dtype=bool)
    d0 = jnp.where(eye, 0.0, dist.astype(jnp.float32))
    cols = jnp.broadcast_to(jnp.arange(n, dtype=jnp.int32)[None, :], (n, n))
    nh0 = jnp.where(eye, cols, jnp.where(jnp.isfinite(d0), cols, -1))

    def relax(k, carry):
        d, nh = carry
        via = d[:, k, None] + d[None, k, :]
        better = via < d
        return jnp.where(better, via, d), jnp.where(better, nh[:, k, None], nh)

    return jax.lax.fori_loop(0, n, relax, (d0, nh0))


def _fps_loop(row_fn, mask, n_select, exclude_fn, min_separation):
    """Shared body of Alg. 2; ``row_fn(i) -> (M,)`` gives d(cand_i -> all candidates). The
    callers give ``min_separation`` (their defaults: ``farthest_point_sample``)."""
    m = mask.shape[0]
    dist_list = jnp.where(mask, jnp.inf, -jnp.inf)

    def body(dist_list, _):
        far = jnp.argmax(dist_list).astype(jnp.int32)
        ok = dist_list[far] > min_separation
        new = jnp.minimum(dist_list, _clean(row_fn(far)))
        gone = jnp.arange(m) == far
        if exclude_fn is not None:
            gone = gone | exclude_fn(far)
        new = jnp.where(gone, -jnp.inf, new)
        return jnp.where(ok, new, dist_list), (jnp.where(ok, far, 0), ok)

    rounds = min(n_select, m)  # at most m picks: skip rounds that could only be empty
    _, (idx, sel) = jax.lax.scan(body, dist_list, None, length=rounds)
    pad = n_select - rounds
    return (jnp.concatenate([idx, jnp.zeros((pad,), jnp.int32)]),
            jnp.concatenate([sel, jnp.zeros((pad,), bool)]))


def farthest_point_sample(dist: jax.Array, mask: jax.Array, n_select: int,
                          min_separation: float | jax.Array = -1.0):
    """Greedy latent sparsification (paper Alg. 2) under directed temporal distance.

    ``DistList[j] = min over selected s of dist[s, j]`` (= TemporalDist(s -> e_j), as Alg. 2
    line 6 writes it); each round selects ``argmax DistList`` among masked, unselected
    candidates. The first pick is the first masked candidate (all start at inf). Selection stops
    (mask False for the remaining slots) when candidates run out or the farthest remaining one
    is within ``min_separation``: the default -1 (any negative) never, as Alg. 2; 0 drops the
    candidates read at 0 (duplicates, and with the clamp of ``TemporalDist`` any pair whose
    Q >= 0).

    Returns selected_idx (n_select,) int32 (0 in unused slots) and selected_mask (n_select,).
    """
    if dist.ndim != 2 or dist.shape[0] != dist.shape[1] or dist.shape[0] != mask.shape[0]:
        raise ValueError(f"dist must be (M, M) and mask (M,), got {dist.shape}, {mask.shape}")
    if n_select < 1:
        raise ValueError(f"n_select must be >= 1, got {n_select}")
    return _fps_loop(lambda i: dist[i], mask.astype(bool), n_select, None, min_separation)


def _rows(mask, x):
    """Broadcast a (N,) mask against (N, ...) rows."""
    return mask.reshape(mask.shape + (1,) * (x.ndim - 1))


def empty_graph(max_nodes: int, obs_shape: int | tuple[int, ...], dtype=jnp.float32) -> GraphState:
    """A graph with no nodes (before the first rebuild)."""
    n = max_nodes
    obs_shape = (obs_shape,) if isinstance(obs_shape, int) else tuple(obs_shape)
    return GraphState(
        nodes=jnp.zeros((n,) + obs_shape, dtype), node_mask=jnp.zeros((n,), bool),
        # explicit float32: weak-typed leaves lose their weak type in a checkpoint, and a
        # restored state would then retrace the train chunk
        node_code=-jnp.ones((n,), jnp.int32), edge_dist=jnp.full((n, n), jnp.inf, jnp.float32),
        row_min=jnp.full((n,), jnp.inf, jnp.float32),
        geodesic=jnp.where(jnp.eye(n, dtype=bool), 0.0, jnp.inf).astype(jnp.float32),
        next_hop=jnp.where(jnp.eye(n, dtype=bool), jnp.arange(n, dtype=jnp.int32)[None], -1),
        cutoff=jnp.asarray(0.0, jnp.float32))


def build_graph(candidates: jax.Array, cand_mask: jax.Array, pairwise_dist_fn: Callable,
                max_nodes: int = 300, cutoff: float | jax.Array = 10.0,
                cand_codes: jax.Array | None = None,
                min_separation: float | jax.Array = -1.0,
                hop_cost: float | jax.Array = 0.0) -> GraphState:
    """Rebuild the landmark graph (Alg. 1 line 21; Sec. 4.2).

    1. Farthest-point sparsification (Alg. 2) of the masked candidates to <= ``max_nodes``;
       up to ``DENSE_FPS_MAX`` candidates on the full (M, M) matrix, beyond that with rows
       computed on demand (``max_nodes * M`` critic calls, not ``M * M``); no early stop
       unless ``min_separation`` >= 0 (``farthest_point_sample``).
       Candidates sharing a VQ code (``cand_codes``) are the same decoded landmark: selecting
       one removes the others.
    2. Pairwise d(i -> j) among the nodes; edge i -> j (i != j, both valid) when
       ``d < cutoff`` or ``d < 1.2 * min_{k != i} d(i -> k)``.
    3. Floyd-Warshall geodesics (Eq. 4) and next hops over the edge lengths ``d + hop_cost``
       (``hop_cost`` 0: Eq. 4's sum of distances; 1: the sum of step counts when ``d`` reads
       one step short, as the agent's TemporalDist does). ``edge_dist`` keeps ``d``.
    ``cutoff`` and ``hop_cost`` may be traced (sweeps); ``max_nodes`` is static.
    """
    if candidates.ndim < 2:
        raise ValueError(f"candidates must be (M, *obs_shape), got shape {candidates.shape}")
    m = candidates.shape[0]
    if cand_mask.shape != (m,):
        raise ValueError(f"cand_mask must have shape ({m},), got {cand_mask.shape}")
    if max_nodes < 1:
        raise ValueError(f"max_nodes must be >= 1, got {max_nodes}")
    cand_mask = cand_mask.astype(bool)
    codes = (jnp.arange(m, dtype=jnp.int32) if cand_codes is None
             else cand_codes.astype(jnp.int32))
    exclude = None if cand_codes is None else (lambda i: codes == codes[i])
    if m <= DENSE_FPS_MAX:  # one batched (M, M) call beats M sequential row calls
        dense = pairwise_dist_fn(candidates, candidates)
        row_fn = lambda i: dense[i]
    else:
        row_fn = lambda i: pairwise_dist_fn(candidates[i][None], candidates)[0]
    idx, node_mask = _fps_loop(row_fn, cand_mask, max_nodes, exclude, min_separation)
    nodes = jnp.where(_rows(node_mask, candidates), candidates[idx], 0).astype(candidates.dtype)
    node_code = jnp.where(node_mask, codes[idx], -1)

    cutoff = jnp.asarray(cutoff, jnp.float32)
    d = _clean(pairwise_dist_fn(nodes, nodes))
    valid = node_mask[:, None] & node_mask[None, :] & ~jnp.eye(max_nodes, dtype=bool)
    d = jnp.where(valid, d, jnp.inf)
    row_min = jnp.min(d, axis=1)
    edge = valid & ((d < cutoff) | (d < EDGE_RATIO * row_min[:, None]))
    edge_dist = jnp.where(edge, d, jnp.inf)
    geodesic, next_hop = floyd_warshall(edge_dist + jnp.asarray(hop_cost, jnp.float32))
    return GraphState(nodes=nodes, node_mask=node_mask, node_code=node_code, edge_dist=edge_dist,
                      row_min=row_min, geodesic=geodesic, next_hop=next_hop, cutoff=cutoff)


def _start_edges(graph: GraphState, start_obs, dist_fn, extra=None):
    """Edges start -> node i by the build rule; ``extra`` joins the min (the goal, if any)."""
    nodes = graph.nodes
    ds = _clean(dist_fn(jnp.broadcast_to(start_obs, nodes.shape), nodes))
    ds = jnp.where(graph.node_mask, ds, jnp.inf)
    smin = jnp.min(ds) if extra is None else jnp.minimum(jnp.min(ds), extra)
    edge = graph.node_mask & ((ds < graph.cutoff) | (ds < EDGE_RATIO * smin))
    return ds, jnp.where(edge, ds, jnp.inf), smin


def switch_on(flag) -> jax.Array:
    """A 0/1 switch (Python bool, number or traced scalar) as a () bool: on when > 0.5."""
    return jnp.asarray(flag, jnp.float32) > 0.5


def geodesic_from_start(graph: GraphState, start_obs: jax.Array, dist_fn: Callable,
                        use_graph: bool | float | jax.Array = True,
                        hop_cost: float | jax.Array = 0.0) -> jax.Array:
    """TemporalDist^G(phi(o_0) -> l_j) (Eq. 4) for every node j: (N,), inf if unreachable.

    The start joins the graph with edges start -> i by the same rule as ``build_graph`` (the
    nearest node is always linked). ``use_graph`` off (False or 0; a traced 0/1 is fine, both
    results are computed and one kept) is the "without graph" ablation (Fig. 9): the direct
    TemporalDist(o_0 -> l_j) instead (inf only on empty slots). ``hop_cost``: as
    ``build_graph``'s (pass the graph's own), added to every edge, the start's and the direct
    distance included.
    """
    hop = jnp.asarray(hop_cost, jnp.float32)
    ds, ds_edge, _ = _start_edges(graph, start_obs, dist_fn)
    geodesic = jnp.min(ds_edge[:, None] + hop + graph.geodesic, axis=0)
    return jnp.where(switch_on(use_graph), geodesic, ds + hop)


def plan_path(graph: GraphState, start_obs: jax.Array, goal_obs: jax.Array, dist_fn: Callable,
              max_waypoints: int, planning: bool | float | jax.Array = True,
              hop_cost: float | jax.Array = 0.0) -> Plan:
    """Waypoints (phi(o_0), w_1..w_n, g) by shortest path through the graph (Sec. 4.3, Alg. 1).

    The start and goal join the graph: edges start -> i and start -> goal by the build rule
    (min over nodes and goal), edges i -> goal when ``d(i -> g) < cutoff`` or
    ``d(i -> g) < 1.2 * row_min[i]``; node-node edges are kept as built. The route is the
    cheaper of the direct edge and start -> i -> ... -> j -> goal. Waypoints are the path's
    nodes (the first ``max_waypoints - 1`` if longer) then the goal; ``budgets[i]`` is
    TemporalDist(w_{i-1} -> w_i) with w_0 = start (the goal's budget from the last kept node).

    Unreachable goal: route to the reachable node nearest to the goal by d(node -> goal), then
    the goal (``reachable`` False). Nothing reachable: the plan is the goal alone.
    ``planning`` off (False or 0; a traced 0/1 is fine) is the "without planning" ablation:
    the plan is the goal alone (same ``reachable`` and ``geodesic_length``).
    ``hop_cost`` (as ``build_graph``'s; pass the graph's own) is added to every edge's length
    when routes are compared and in ``geodesic_length``; ``budgets`` stay the distances ``d``.
    """
    w = max_waypoints
    if w < 1:
        raise ValueError(f"max_waypoints must be >= 1, got {w}")
    nodes = graph.nodes
    goal_obs = goal_obs.astype(nodes.dtype)
    dsg = _clean(dist_fn(start_obs, goal_obs))
    dg = _clean(dist_fn(nodes, jnp.broadcast_to(goal_obs, nodes.shape)))
    dg = jnp.where(graph.node_mask, dg, jnp.inf)
    _, ds_edge, smin = _start_edges(graph, start_obs, dist_fn, extra=dsg)
    g_edge = graph.node_mask & ((dg < graph.cutoff) | (dg < EDGE_RATIO * graph.row_min))
    dg_edge = jnp.where(g_edge, dg, jnp.inf)
    hop = jnp.asarray(hop_cost, jnp.float32)
    direct = jnp.where((dsg < graph.cutoff) | (dsg < EDGE_RATIO * smin), dsg, jnp.inf) + hop

    via_start = ds_edge[:, None] + hop + graph.geodesic  # (i, j): start -> i ~> j
    reach_cost = jnp.min(via_start, axis=0)  # (N,) geodesic start ~> j
    first_hop = jnp.argmin(via_start, axis=0).astype(jnp.int32)
    via_cost = reach_cost + dg_edge + hop
    j_via = jnp.argmin(via_cost).astype(jnp.int32)
    reachable = jnp.isfinite(jnp.minimum(direct, via_cost[j_via]))
    use_direct = direct <= via_cost[j_via]

    fb_dist = jnp.where(jnp.isfinite(reach_cost), dg, jnp.inf)
    j_fb = jnp.argmin(fb_dist).astype(jnp.int32)
    any_node = jnp.isfinite(fb_dist[j_fb])
    j_end = jnp.where(reachable, j_via, j_fb)
    through = jnp.where(reachable, ~use_direct, any_node) & switch_on(planning)
    length = jnp.where(reachable, jnp.minimum(direct, via_cost[j_via]),
                       jnp.where(any_node, reach_cost[j_fb] + dg[j_fb] + hop, dsg + hop))

    def walk(carry, _):
        node, done = carry
        emit = ~done
        nxt = jnp.where(node == j_end, node, graph.next_hop[node, j_end])
        return (nxt, done | (node == j_end)), (node, emit)

    i0 = first_hop[j_end]
    _, (path, path_ok) = jax.lax.scan(walk, (i0, ~through), None, length=w - 1)
    n_path = jnp.sum(path_ok).astype(jnp.int32)
    pad_path = jnp.concatenate([path, jnp.zeros((1,), jnp.int32)])  # (W,)
    prev = jnp.concatenate([jnp.zeros((1,), jnp.int32), path])  # (W,) node before each entry
    hop_len = jnp.where(jnp.arange(w) == 0, ds_edge[pad_path], graph.edge_dist[prev, pad_path])
    last = pad_path[jnp.maximum(n_path - 1, 0)]
    goal_budget = jnp.where(n_path > 0, dg[last], dsg)

    slot = jnp.arange(w)
    is_node = slot < n_path
    waypoints = jnp.where(_rows(is_node, nodes), nodes[pad_path], goal_obs[None])
    budgets = jnp.where(is_node, hop_len, jnp.where(slot == n_path, goal_budget, 0.0))
    return Plan(waypoints=waypoints, budgets=budgets, count=n_path + 1,
                reachable=reachable, geodesic_length=length,
                node_idx=jnp.where(is_node, pad_path, -1).astype(jnp.int32))


def landmarks_from_replay(vq, vq_state, replay_obs: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Replay-landmark ablation (Sec. 4.1, Fig. 9): quantised, decoded buffer observations.

    Returns (candidates (M, obs) = psi(e_c(o)), codes (M,)) for ``build_graph(...,
    cand_codes=codes)``: farthest-point selection then binds on the few thousand candidates.
    ``vq`` is the ``VQVAE`` from ``make_vqvae``.
    """
    codes, _ = vq.quantize(vq_state, replay_obs)
    return vq.decode_codes(vq_state)[codes], codes
