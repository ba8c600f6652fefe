"""Why does a seed's curriculum stall? Inspect the landmark graph of every member of a run.

    python benchmarks/inspect_run.py runs/PointNMaze-... --out diag

Restores the run's latest checkpoint (``train.py``'s run dir: config.json + checkpoints/) into
its exact structure, and for every member (seed / sweep point) evaluates, from a fresh start
observation, what Eq. 5 sees: the graph nodes, their geodesic TemporalDist^G from the start
(inf = unreachable), the top-k set, the uncertainty eta, the share of 4000 curriculum picks per
node, and the plan from the start to the final goal. Writes ``diag.npz`` (every array, per
member), ``diag.png`` (one panel per member, the maze with nodes coloured by geodesic, the
top-k ringed, picks sized by their share, the planned waypoints to the final goal) and prints a
table. State envs: a node's x-y is its observation's first two entries; image envs (-Viz):
the graph is over the landmark images' embeddings and a node's x-y is that of the stored
landmark's state (the plan's waypoints likewise, then the final goal's state).

Graph structure (every env, ``graph_structure``): the directed edges, the share of them under
the cutoff (the others come from the build rule's nearest-neighbour clause), the median edge
TemporalDist, and the strongly connected components with the sinks among them (components no
edge leaves): a graph whose edges all come from the nearest-neighbour clause falls apart into
one-way chains that end in sinks, and nodes past a sink are unreachable from the start.
Image envs (``dropped_landmarks``): how many codes hold a stored landmark, how many of them the
rebuild's farthest-point sparsification left out (it stops once every remaining candidate reads
TemporalDist 0 from a taken node), their x-y distance to the nearest node and how many lie
more than 2 from every node: places the agent has seen that the graph, and so Eq. 5, lost
(grey dots in ``diag.png``).

Critic calibration (state envs): probe observations at the cell centres of a shortest path
from the start cell to the first goal cell (``maze.shortest_cell_path``; cell k lies
``k * scale`` along it), each the start observation with its x-y moved there (heading and
velocities kept). ``probe_d`` is TemporalDist(start -> probe) from the graph critic: the point
moves at most 1 per step, so a calibrated critic reads at least about the path length (plus
turning), and a critic that reads much less is optimistic. ``probe_d_landmark_start`` is the
same with the start replaced by psi(phi(o_0)), its decoded code, in start and probes: where the
two differ, the start's reset velocities (off the graph critic's training pairs) move the
reading. For image envs the probes are empty.

Critic against its own data (every env, ``buffer_pairs``): TemporalDist(o_t -> o_{t+k}) for
pairs k steps apart in the member's last 64 RL-buffer episodes, the pairs HER relabels the
graph critic on (goal = an achieved observation); the median of 512 pairs per k. The episode
did get from o_t to o_{t+k} in k steps, so a critic that reads well above k is pessimistic on
its own training pairs (a reading below k can be right: the goal counts as reached within the
env's radius, and a better policy takes a shorter way). Late in a run many pairs are an agent
sitting at its goal (distance 0 for any k), so the table is repeated over the pairs whose x-y
lie farther apart than the goal radius, with their share.

Critic against the maze (every env, ``geodesic_check``): the same pairs' free-space geodesic
(``maze.free_space_geodesic``: the shortest x-y way round the walls grown by the collision
radius), the lower bound the other way. The point moves at most 1 per step, so from o_t it
needs at least ``geodesic - goal_radius`` steps to reach o_{t+k}'s disc, and a critic reading
``d + 1`` below that overrates its policy (optimistic); the table gives the median of
``(d + 1) / (geodesic - goal_radius)`` and the share of pairs under 1, over pairs farther apart
than ``goal_radius + 1``. For the ant (no speed bound) the ratio is steps per unit of way. The
path probes' geodesic from the origin is printed with their table.

Critic on the graph's own nodes (every env, ``node_pair_check``): TemporalDist between every
ordered pair of nodes against their maze geodesic, as above (ratio, share below the bound), and
the rank correlation of the two; most node pairs come from different episodes, which HER never
pairs, so this is where the graph's edges are rated off the critic's training pairs. And the
rank correlation of the nodes' graph geodesic from the start (what Eq. 5's top-k sorts by) with
their maze geodesic from the origin (the start): near 0, the top-k is no frontier.

How far the agent goes (every env, ``episode_excursions``): per episode, the farthest x-y
distance from the episode's first observation, as the median over the member's last 64
buffer episodes and over its random-phase episodes (the first ``random_iters * num_envs``,
NaN once the ring buffer has overwritten them). A policy whose episodes stay closer to their
start than random actions do has learnt to stand still.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def path_probes_xy(spec):
    """(P, 2) x-y of the cell centres along a shortest start -> first-goal path, the start
    cell left out, and (P,) their distance along the path."""
    from envs_mjx import maze as maze_lib

    cells = maze_lib.shortest_cell_path(spec)[1:]
    xy = np.array([spec.cell_center(i, j) for i, j in cells], np.float32).reshape(-1, 2)
    return xy, spec.scale * np.arange(1, len(cells) + 1, dtype=np.float32)


BUFFER_KS = (1, 2, 4, 8, 16, 32, 64, 128)


def pair_ks(n_obs: int) -> list[int]:
    """The gaps k of ``BUFFER_KS`` that fit episodes of ``n_obs`` observations (H + 1)."""
    return [k for k in BUFFER_KS if k < n_obs]


def buffer_pairs(obs, size, insert_pos, k: int, key, n_pairs: int = 512, n_recent: int = 64):
    """``n_pairs`` pairs (o_t, o_{t+k}) from an episode ring buffer's ``obs`` (E, H + 1, ...),
    episode uniform among its last ``min(size, n_recent)`` filled ones (the newest is
    ``insert_pos - 1``), t uniform in [0, H + 1 - k)."""
    import jax
    import jax.numpy as jnp

    n_ep, steps = obs.shape[:2]
    k_e, k_t = jax.random.split(key)
    back = jax.random.randint(k_e, (n_pairs,), 0, jnp.clip(jnp.minimum(size, n_recent), 1))
    ep = (insert_pos - 1 - back) % n_ep
    t = jax.random.randint(k_t, (n_pairs,), 0, steps - k)
    return obs[ep, t], obs[ep, t + k]


def episode_excursions(xy_of, obs, size, slots, valid):
    """Median over the episodes in ring-buffer ``slots`` (in [0, E); those below ``size`` and
    where ``valid``) of each episode's farthest x-y distance from its first observation;
    ``xy_of`` maps observations to x-y."""
    import jax.numpy as jnp

    xy = xy_of(obs[slots])  # (n, H + 1, 2)
    far = jnp.max(jnp.linalg.norm(xy - xy[:, :1], axis=-1), axis=1)
    return jnp.nanmedian(jnp.where(valid & (slots < jnp.maximum(size, 1)), far, jnp.nan))


def pair_geodesics(pair_xy, spec, radius: float) -> np.ndarray:
    """The free-space maze geodesic between the two ends of each pair: ``pair_xy`` (..., 2, 2)
    -> (...)."""
    from envs_mjx import maze as maze_lib

    xy = np.asarray(pair_xy, np.float64)
    return np.asarray(maze_lib.free_space_geodesic(
        spec, xy[..., 0, :].reshape(-1, 2), xy[..., 1, :].reshape(-1, 2), radius)
    ).reshape(xy.shape[:-2])


def geodesic_check(pair_d, pair_xy, spec, goal_radius: float, radius: float,
                   geo=None) -> dict:
    """The critic's TemporalDist on buffer pairs against the pairs' free-space maze geodesic
    (``maze.free_space_geodesic`` with collision ``radius``). ``pair_d`` (K, P) readings and
    ``pair_xy`` (K, P, 2, 2) the x-y of each pair's ends, per gap k. Over the pairs whose
    geodesic exceeds ``goal_radius + 1`` (reaching the goal disc takes the point at least
    ``geodesic - goal_radius`` steps, and a goal reached on step n reads n - 1): per k the
    median geodesic, the median of ``(d + 1) / (geodesic - goal_radius)`` (at least 1 for a
    point critic that does not overrate its policy; for the ant, steps per unit of geodesic)
    and the share with ``d + 1 < geodesic - goal_radius``, and how many pairs counted.
    ``geo`` (K, P): the pairs' geodesics where the caller has them already (fixed pairs read
    at every evaluation), else computed here from ``pair_xy``."""
    d = np.asarray(pair_d, np.float64)
    geo = pair_geodesics(pair_xy, spec, radius) if geo is None else geo
    geo = np.asarray(geo, np.float64).reshape(d.shape)
    far = np.isfinite(geo) & (geo > goal_radius + 1.0)
    out = {"geodesic": [], "ratio": [], "below": [], "count": []}
    for dk, gk, fk in zip(d, geo, far):
        ratio = (dk[fk] + 1.0) / (gk[fk] - goal_radius)
        out["count"].append(int(fk.sum()))
        out["geodesic"].append(float(np.median(gk[fk])) if fk.any() else float("nan"))
        out["ratio"].append(float(np.median(ratio)) if fk.any() else float("nan"))
        out["below"].append(float(np.mean(ratio < 1.0)) if fk.any() else float("nan"))
    return out


def node_pair_check(pair_d, nodes_xy, node_mask, spec, goal_radius: float, radius: float) -> dict:
    """The critic's TemporalDist between the graph's own nodes against their maze geodesic:
    ``pair_d`` (N, N) all-pairs readings (i -> j), ``nodes_xy`` (N, 2), ``node_mask`` (N,).
    Over the ordered pairs of distinct nodes the same figures as ``geodesic_check`` (pairs
    whose geodesic exceeds ``goal_radius + 1``: median geodesic, median ``(d + 1) /
    (geodesic - goal_radius)``, share below 1, count), and ``rank_corr``, the Spearman rank
    correlation of d with the geodesic over every pair of distinct nodes with a finite geodesic
    (NaN under 3 pairs or where either is constant). Unlike the buffer pairs (o_t, o_{t+k} of
    one episode, the pairs HER trains the graph critic on), most node pairs come from different
    episodes: a critic that reads them far below the bound, or that does not order them by
    geodesic, rates the graph's edges on pairs it never trained on."""
    mask = np.asarray(node_mask, bool)
    d = np.asarray(pair_d, np.float64)
    xy = np.asarray(nodes_xy, np.float64)
    i, j = np.nonzero(mask[:, None] & mask[None] & ~np.eye(mask.shape[0], dtype=bool))
    pair_xy = np.stack([xy[i], xy[j]], axis=1)[None]  # (1, P, 2, 2)
    out = {k: v[0] for k, v in geodesic_check(d[i, j][None], pair_xy, spec, goal_radius,
                                              radius).items()} if i.size else \
        {"geodesic": float("nan"), "ratio": float("nan"), "below": float("nan"), "count": 0}
    out["rank_corr"] = float("nan")
    if i.size:
        from envs_mjx import maze as maze_lib
        out["rank_corr"] = rank_corr(d[i, j], maze_lib.free_space_geodesic(spec, xy[i], xy[j],
                                                                           radius))
    return out


def rank_corr(a, b) -> float:
    """Spearman rank correlation of ``a`` and ``b`` (1-D, alike) over the entries where both are
    finite; ties share their mean rank. NaN under 3 such entries or where either is constant."""
    from scipy.stats import rankdata  # scipy comes with jax

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    ok = np.isfinite(a) & np.isfinite(b)
    if ok.sum() < 3:
        return float("nan")
    ra, rb = rankdata(a[ok]), rankdata(b[ok])
    return float(np.corrcoef(ra, rb)[0, 1]) if ra.std() > 0 and rb.std() > 0 else float("nan")


def graph_structure(edge_dist, geodesic, node_mask, cutoff: float) -> dict:
    """How a member's landmark graph hangs together, from its directed edges (finite
    ``edge_dist[i, j]``: edge i -> j and its TemporalDist) and all-pairs ``geodesic`` (N, N):
    edge count, the share of edges under ``cutoff`` (the rest come from the build rule's
    nearest-neighbour clause, ``d < 1.2 * min_k d(i -> k)``), the median edge TemporalDist,
    the strongly connected components (nodes that reach each other), the largest one, and the
    sinks (components no edge leaves). NumPy arrays in, plain numbers out."""
    mask = np.asarray(node_mask, bool)
    ed = np.where(mask[:, None] & mask[None], np.asarray(edge_dist, float), np.inf)
    np.fill_diagonal(ed, np.inf)
    reach = np.isfinite(np.asarray(geodesic, float)) & mask[:, None] & mask[None]
    np.fill_diagonal(reach, mask)
    comp = np.full(mask.shape[0], -1)
    for i in np.nonzero(mask)[0]:
        if comp[i] < 0:
            comp[reach[i] & reach[:, i] & (comp < 0)] = comp.max() + 1
    n_comp = int(comp.max() + 1)
    edges = np.isfinite(ed)
    leaves = np.zeros(n_comp, bool)
    src, dst = np.nonzero(edges)
    leaves[comp[src][comp[src] != comp[dst]]] = True
    d = ed[edges]
    return {"edges": int(edges.sum()),
            "edges_under_cutoff": float(np.mean(d < cutoff)) if d.size else float("nan"),
            "median_edge_d": float(np.median(d)) if d.size else float("nan"),
            "components": n_comp,
            "largest_component": int(np.bincount(comp[mask]).max()) if mask.any() else 0,
            "sink_components": int(np.sum(~leaves))}


def dropped_landmarks(filled, lm_xy, node_code, node_mask,
                      far: float = 2.0) -> tuple[dict, np.ndarray]:
    """Image envs: which filled landmarks (one stored observation per VQ code) the graph
    rebuild left out. Farthest-point sparsification (``graph.build_graph``) stops taking
    candidates once every remaining one reads TemporalDist 0 from a taken node, so a critic that
    reads distinct places as 0 apart drops them. ``filled`` (K,), ``lm_xy`` (K, 2) the
    landmarks' x-y, ``node_code`` / ``node_mask`` (N,) the graph's. Returns the counts, the
    dropped landmarks' x-y distance to the nearest node (median, max) and how many lie farther
    than ``far`` from every node (places the graph lost); and the (K,) mask of the left-out."""
    filled = np.asarray(filled, bool)
    lm_xy = np.asarray(lm_xy, np.float64)
    codes = np.asarray(node_code)[np.asarray(node_mask, bool)]
    taken = np.zeros(filled.shape[0], bool)
    taken[codes[codes >= 0]] = True
    dropped = filled & ~taken
    out = {"landmarks_filled": int(filled.sum()), "landmarks_dropped": int(dropped.sum()),
           "dropped_to_node_median": float("nan"), "dropped_to_node_max": float("nan"),
           "dropped_far": 0, "dropped_far_threshold": far}
    if dropped.any() and taken.any():
        d = np.linalg.norm(lm_xy[dropped][:, None] - lm_xy[taken][None], axis=-1).min(axis=1)
        out.update(dropped_to_node_median=float(np.median(d)), dropped_to_node_max=float(d.max()),
                   dropped_far=int((d > far).sum()))
    return out, dropped


def state_endpoints(trainer, m, key):
    """State envs: a fresh start observation, the first final goal, and the member's
    TemporalDist (what ``inspect_member`` and ``recut_member`` plan between)."""
    import jax.numpy as jnp

    start = trainer.env.reset(key).obs
    goal = jnp.asarray(trainer.env.final_goals[0], jnp.float32)
    return start, goal, lambda a, b: trainer.agent.temporal_distance(m.agent, a, b)


def recut_member(trainer, m, hp, key, cutoffs):
    """State envs: the member's graph rebuilt on its own nodes and critic with each of
    ``cutoffs`` (build_graph's rule, FPS rerun on the nodes, so at the run's own cutoff it can
    differ from the stored graph by a few edges); per cutoff the nodes reachable from the
    graph's start, whether the plan to the first final goal reaches it, its geodesic length,
    and the directed edges with their TemporalDist (for ``graph_structure``)."""
    import jax
    import jax.numpy as jnp

    from cqm_jax import graph as graph_lib

    g = m.graph
    start, goal, dist = state_endpoints(trainer, m, key)
    gstart = trainer.graph_start(m, hp, start)
    pairwise = lambda a, b: trainer.agent.pairwise_temporal_distance(m.agent, a, b)
    hop = hp["graph_hop_cost"]

    def one(cut):
        gc = graph_lib.build_graph(g.nodes, g.node_mask, pairwise, trainer.max_nodes, cut,
                                   cand_codes=g.node_code, hop_cost=hop,
                                   min_separation=trainer.cfg.landmark_min_separation)
        d = graph_lib.geodesic_from_start(gc, gstart, dist, 1.0, hop)
        plan = graph_lib.plan_path(gc, gstart, goal, dist, trainer.cfg.max_waypoints, 1.0, hop)
        return {"reach": jnp.sum(jnp.isfinite(d) & gc.node_mask), "node_mask": gc.node_mask,
                "plan_reachable": plan.reachable, "plan_length": plan.geodesic_length,
                "edge_dist": gc.edge_dist, "geodesic": gc.geodesic}

    return jax.lax.map(one, jnp.asarray(cutoffs, jnp.float32))


def inspect_member(trainer, m, hp, key, probe_xy, n_picks: int = 4000):
    """What Eq. 5 and the planner see for one member from a fresh start. State envs: on the
    graph of observations, to the first final goal, and TemporalDist(start -> probe) for the
    (P, 2) ``probe_xy`` (``path_probes_xy``). Image envs: on the embedded landmark graph
    (as ``Trainer._choose_goals_image`` / ``_plan_image`` do), to the reset's final goal, x-y
    from the landmarks' states; no probes."""
    import jax
    import jax.numpy as jnp

    from cqm_jax import curriculum as curr_lib
    from cqm_jax import graph as graph_lib

    cfg, env, agent = trainer.cfg, trainer.env, trainer.agent
    g = m.graph
    probe_d = probe_d_q = jnp.zeros((0,), jnp.float32)
    if trainer.image:
        graph, dist = trainer._embedded(m)
        s0 = env.reset(key)  # with the final goal's image and state
        start, goal = agent.embed(m.agent, s0.obs), agent.embed(m.agent, s0.goal)
        node_states = trainer._node_states(m)
        waypoint_states = lambda plan: jnp.where(
            (plan.node_idx >= 0)[:, None], node_states[jnp.maximum(plan.node_idx, 0)],
            s0.goal_state[None])
    else:
        graph = g
        start, goal, dist = state_endpoints(trainer, m, key)
        node_states = g.nodes
        waypoint_states = lambda plan: plan.waypoints
        probe_xy = jnp.asarray(probe_xy)
        probes = jnp.broadcast_to(start, (probe_xy.shape[0],) + start.shape).at[:, :2].set(probe_xy)
        probe_d = dist(start[None], probes)
        # the same from psi(phi(o_0)), the start's own landmark (heading and velocities of a
        # decoded code): tells the start's reset velocities apart from the critic's calibration
        start_q = trainer.vq.reconstruct(m.vq, start)
        probes_q = jnp.broadcast_to(start_q, probes.shape).at[:, :2].set(probe_xy)
        probe_d_q = dist(start_q[None], probes_q)
    # the graph's start as the trainer takes it (state envs: psi(phi(o_0)) with start_landmark)
    gstart = start if trainer.image else trainer.graph_start(m, hp, start)
    d_start = graph_lib.geodesic_from_start(graph, gstart, dist, hp["use_graph"],
                                            hp["graph_hop_cost"])
    # Eq. 5's counts as the trainer takes them (recent_counts on: the VQ buffer's codes)
    eta = curr_lib.node_uncertainty(trainer._visit_counts(m, jax.random.fold_in(key, 2), hp),
                                    g.node_code, hp["eta_eps"])
    pick = jax.vmap(lambda k: curr_lib.sample_curriculum_goal(
        k, node_states, g.node_mask, d_start, eta, cfg.top_k, hp["reachable_only"])[1])
    idx = pick(jax.random.split(jax.random.fold_in(key, 1), n_picks))
    share = jnp.zeros(g.node_mask.shape[0]).at[jnp.maximum(idx, 0)].add(1.0) / n_picks
    plan = graph_lib.plan_path(graph, gstart, goal, dist, cfg.max_waypoints, hp["planning"],
                               hp["graph_hop_cost"])
    # every ordered pair of the graph's own nodes (node_pair_check)
    node_pair_d = dist(graph.nodes[:, None], graph.nodes[None])
    buf = m.buffer
    pair_d, moving_d, moving, pair_all, pair_xy = [], [], [], [], []
    for k in pair_ks(buf.obs.shape[1]):
        k_pairs = jax.random.fold_in(key, 100 + k)
        a, b = buffer_pairs(buf.obs, buf.size, buf.insert_pos, k, k_pairs)
        # image envs: the same draws from the states the images show
        sa, sb = (buffer_pairs(buf.states, buf.size, buf.insert_pos, k, k_pairs)
                  if trainer.image else (a, b))
        d = agent.temporal_distance(m.agent, a, b)
        move = jnp.linalg.norm(env.xy(sa) - env.xy(sb), axis=-1) > env.goal_radius
        pair_d.append(jnp.median(d))
        moving_d.append(jnp.nanmedian(jnp.where(move, d, jnp.nan)))
        moving.append(jnp.mean(move))
        pair_all.append(d)
        pair_xy.append(jnp.stack([env.xy(sa), env.xy(sb)], axis=1))
    pair_d, moving_d, moving = jnp.stack(pair_d), jnp.stack(moving_d), jnp.stack(moving)
    states = buf.states if trainer.image else buf.obs
    n_ep = states.shape[0]
    back = jnp.arange(min(64, n_ep))
    recent = (buf.insert_pos - 1 - back) % n_ep
    # before the ring wraps, the slots past the newest wrap round to unfilled ones (>= size)
    excursion_recent = episode_excursions(env.xy, states, buf.size, recent, True)
    n_random = min(trainer.sizes["random_iters"] * cfg.num_envs, n_ep)
    excursion_random = episode_excursions(env.xy, states, buf.size, jnp.arange(max(n_random, 1)),
                                          n_random > 0)
    lm_filled = m.images.landmarks.filled if trainer.image else jnp.zeros((0,), bool)
    lm_xy = env.xy(m.images.landmarks.state) if trainer.image else jnp.zeros((0, 2))
    return {"nodes_xy": env.xy(node_states), "node_mask": g.node_mask, "d_start": d_start,
            "landmark_filled": lm_filled, "landmark_xy": lm_xy, "node_code": g.node_code,
            "eta": eta, "pick_share": share, "edge_count": jnp.sum(jnp.isfinite(g.edge_dist), 1),
            "edge_dist": g.edge_dist, "geodesic": g.geodesic,
            "plan_xy": env.xy(waypoint_states(plan)), "plan_count": plan.count,
            "plan_reachable": plan.reachable, "plan_length": plan.geodesic_length,
            "d_direct_start_final": dist(gstart, goal), "alpha": m.alpha, "kl": m.kl,
            "last_goals_xy": env.xy(m.last_goals), "last_is_final": m.last_is_final,
            "probe_d": probe_d, "probe_d_landmark_start": probe_d_q, "buffer_pair_d": pair_d,
            "buffer_pair_d_moving": moving_d, "buffer_pair_moving": moving,
            "node_pair_d": node_pair_d, "buffer_pair_d_all": jnp.stack(pair_all), "buffer_pair_xy": jnp.stack(pair_xy),
            "excursion_recent": excursion_recent, "excursion_random": excursion_random}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--out", default=None, help="folder for diag.npz / diag.png (default run_dir)")
    ap.add_argument("--recut", default="", metavar="C1,C2,...",
                    help="state envs: also rebuild every member's graph on its own nodes and "
                         "critic with these edge cutoffs and tabulate reach and plans "
                         "(diag.json 'recut')")
    args = ap.parse_args()
    try:
        cutoffs = [float(v) for v in args.recut.split(",") if v.strip()]
    except ValueError:
        ap.error(f"--recut: comma-separated positive numbers, got {args.recut!r}")
    if any(not c > 0 for c in cutoffs):
        ap.error(f"--recut: cutoffs must be positive, got {args.recut!r}")

    import jax

    from cqm_jax.plots import draw_maze
    from cqm_jax.train import open_run, restore_run_state

    cfg, labels, hp, env, trainer = open_run(args.run_dir)
    if cutoffs and trainer.image:
        ap.error(f"--recut: state envs only (the graph of {cfg.env} is over image embeddings)")
    state, prog = restore_run_state(args.run_dir, trainer)
    probe_xy, probe_len = (np.zeros((0, 2), np.float32), np.zeros((0,), np.float32)) \
        if trainer.image else path_probes_xy(env.spec)
    f = jax.jit(jax.vmap(lambda m, h: inspect_member(trainer, m, h, jax.random.PRNGKey(7),
                                                      probe_xy)))
    with trainer.precision():  # the critic read at the precision it was trained with
        out = jax.device_get(f(state.members, hp))
    out = {k: np.asarray(v) for k, v in out.items()}
    out_dir = args.out or args.run_dir
    os.makedirs(out_dir, exist_ok=True)
    np.savez_compressed(os.path.join(out_dir, "diag.npz"), labels=np.array(labels),
                        env_steps=int(state.env_steps), **out)

    # the maze geodesic of the buffer pairs: the point's wall rule keeps its centre 0.4 from a
    # wall face; the ant's sphere torso (radius 0.25) may come nearer, so a smaller radius there
    # (a shorter geodesic: still a lower bound on the torso's way)
    from envs_mjx import ant as ant_lib
    from envs_mjx import maze as maze_lib
    from envs_mjx import point as point_lib
    radius = 0.2 if isinstance(env, ant_lib.AntMazeEnv) else point_lib.AGENT_RADIUS
    geo_checks = [geodesic_check(out["buffer_pair_d_all"][i], out["buffer_pair_xy"][i],
                                 env.spec, env.goal_radius, radius) for i in range(len(labels))]
    # Eq. 5's top-k ranks the nodes by their graph geodesic from the start: does it order
    # them as the maze does from the start (the origin)?
    start_geo = [maze_lib.free_space_geodesic(env.spec, np.zeros_like(out["nodes_xy"][i]),
                                              out["nodes_xy"][i], radius)
                 for i in range(len(labels))]
    node_checks = [node_pair_check(out["node_pair_d"][i], out["nodes_xy"][i], out["node_mask"][i],
                                   env.spec, env.goal_radius, radius) for i in range(len(labels))]
    probe_geo = (maze_lib.free_space_geodesic(env.spec, np.zeros_like(probe_xy), probe_xy, radius)
                 if len(probe_xy) else np.zeros(0))
    rows = []
    left_out = []  # per member, image envs: the mask of the landmarks the graph left out
    probe_len = probe_len.tolist()
    buffer_ks = pair_ks(state.members.buffer.obs.shape[2])
    fxy = np.asarray(env.xy(env.final_goals))
    # the random-phase episodes are gone once the ring buffer has wrapped
    random_kept = int(state.env_steps) // env.horizon <= state.members.buffer.obs.shape[1]
    for i, lab in enumerate(labels):
        mask = out["node_mask"][i]
        d = out["d_start"][i]
        reach = mask & np.isfinite(d)
        xy = out["nodes_xy"][i]
        to_final = np.min(np.linalg.norm(xy[:, None] - fxy[None], axis=-1), 1)
        share = out["pick_share"][i]
        drop, gone = (dropped_landmarks(out["landmark_filled"][i], out["landmark_xy"][i],
                                        out["node_code"][i], mask) if trainer.image else ({}, None))
        left_out.append(gone)
        rows.append({"member": lab, "nodes": int(mask.sum()), "reachable": int(reach.sum()),
                     **drop,
                     "max_geodesic": float(d[reach].max()) if reach.any() else float("nan"),
                     "nearest_node_to_final": float(to_final[mask].min()) if mask.any() else float("nan"),
                     "picks_dist_to_final": float(np.sum(share * to_final)),
                     "plan_reachable": bool(out["plan_reachable"][i]),
                     "plan_waypoints": int(out["plan_count"][i]),
                     "alpha": float(out["alpha"][i]), "kl": float(out["kl"][i]),
                     **graph_structure(out["edge_dist"][i], out["geodesic"][i], mask,
                                       float(np.asarray(hp["cutoff"])[i])),
                     "probe_path_length": probe_len,
                     "probe_d": [round(float(v), 2) for v in out["probe_d"][i]],
                     "probe_d_landmark_start": [round(float(v), 2)
                                                for v in out["probe_d_landmark_start"][i]],
                     "buffer_pair_k": buffer_ks,
                     "buffer_pair_d": [round(float(v), 2) for v in out["buffer_pair_d"][i]],
                     "buffer_pair_d_moving": [round(float(v), 2)
                                              for v in out["buffer_pair_d_moving"][i]],
                     "buffer_pair_moving": [round(float(v), 3)
                                            for v in out["buffer_pair_moving"][i]],
                     "buffer_pair_geodesic": [round(v, 2) for v in geo_checks[i]["geodesic"]],
                     "buffer_pair_steps_per_unit": [round(v, 3) for v in geo_checks[i]["ratio"]],
                     "buffer_pair_below_bound": [round(v, 3) for v in geo_checks[i]["below"]],
                     "buffer_pair_far_count": geo_checks[i]["count"],
                     "node_pair_geodesic": round(node_checks[i]["geodesic"], 2),
                     "node_pair_steps_per_unit": round(node_checks[i]["ratio"], 3),
                     "node_pair_below_bound": round(node_checks[i]["below"], 3),
                     "node_pair_far_count": node_checks[i]["count"],
                     "node_pair_rank_corr": round(node_checks[i]["rank_corr"], 3),
                     "start_geodesic_rank_corr": round(rank_corr(
                         np.where(out["node_mask"][i], out["d_start"][i], np.nan),
                         start_geo[i]), 3),
                     "excursion_recent": float(out["excursion_recent"][i]),
                     "excursion_random": float(out["excursion_random"][i]) if random_kept
                     else float("nan")})
    recut = []
    if cutoffs:
        fr = jax.jit(jax.vmap(lambda m, h: recut_member(trainer, m, h, jax.random.PRNGKey(7),
                                                         cutoffs)))
        with trainer.precision():
            rc = {k: np.asarray(v) for k, v in jax.device_get(fr(state.members, hp)).items()}
        for i, lab in enumerate(labels):
            for j, c in enumerate(cutoffs):
                recut.append({"member": lab, "cutoff": c, "reachable": int(rc["reach"][i, j]),
                              "plan_reachable": bool(rc["plan_reachable"][i, j]),
                              "plan_length": float(rc["plan_length"][i, j]),
                              **graph_structure(rc["edge_dist"][i, j], rc["geodesic"][i, j],
                                                rc["node_mask"][i, j], c)})
    with open(os.path.join(out_dir, "diag.json"), "w") as fh:
        json.dump({"env_steps": int(state.env_steps), "chunk": prog.get("chunk"),
                   "geodesic_radius": radius,
                   "probe_geodesic": [round(float(v), 2) for v in probe_geo], "rows": rows,
                   **({"recut": recut} if recut else {})}, fh, indent=1)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cqm_jax.plots import save_png
    n = len(labels)
    cols = min(n, 4)
    r = (n + cols - 1) // cols
    fig, axes = plt.subplots(r, cols, figsize=(4 * cols, 4 * r), squeeze=False)
    for i, lab in enumerate(labels):
        ax = axes[i // cols][i % cols]
        draw_maze(ax, env.spec)
        mask, d, xy = out["node_mask"][i], out["d_start"][i], out["nodes_xy"][i]
        fin = mask & np.isfinite(d)
        if trainer.image:
            gone = left_out[i]
            lxy = out["landmark_xy"][i][gone]
            ax.scatter(lxy[:, 0], lxy[:, 1], s=8, c="0.6", zorder=2,
                       label=f"landmarks not in the graph ({gone.sum()})")
        sc = ax.scatter(xy[fin, 0], xy[fin, 1], c=d[fin], s=12, cmap="viridis", zorder=3)
        inf = mask & ~np.isfinite(d)
        ax.scatter(xy[inf, 0], xy[inf, 1], marker="x", c="tab:red", s=14, zorder=3,
                   label=f"unreachable ({inf.sum()})")
        share = out["pick_share"][i]
        pk = share > 0
        ax.scatter(xy[pk, 0], xy[pk, 1], s=600 * share[pk] + 10, facecolors="none",
                   edgecolors="tab:orange", zorder=4, label="Eq. 5 picks")
        c = int(out["plan_count"][i])
        p = out["plan_xy"][i][:c]
        ax.plot(np.r_[0.0, p[:, 0]], np.r_[0.0, p[:, 1]], "-o", c="tab:pink", ms=3, lw=1,
                zorder=5, label="plan to final goal")
        ax.scatter(fxy[:, 0], fxy[:, 1], marker="*", s=120, c="tab:red", zorder=6)
        ax.set_title(f"{lab}: alpha {out['alpha'][i]:.2f}, KL {out['kl'][i]:.0f}", fontsize=8)
        ax.legend(fontsize=6, loc="lower right")
        fig.colorbar(sc, ax=ax, fraction=0.04)
    for j in range(n, r * cols):
        axes[j // cols][j % cols].axis("off")
    fig.suptitle(f"{cfg.env} at {int(state.env_steps):,} env steps: geodesic from start "
                 f"(colour), Eq. 5 picks (rings)", fontsize=10)
    fig.tight_layout()
    save_png(fig, os.path.join(out_dir, "diag.png"), 100)
    print(f"{'member':>28} nodes reach maxgeo near_final picks_to_final plan_ok wps alpha kl")
    for row in rows:
        print(f"{row['member']:>28} {row['nodes']:5d} {row['reachable']:5d} "
              f"{row['max_geodesic']:6.1f} {row['nearest_node_to_final']:10.2f} "
              f"{row['picks_dist_to_final']:14.2f} {str(row['plan_reachable']):>7} "
              f"{row['plan_waypoints']:3d} {row['alpha']:.3f} {row['kl']:.1f}")
    if trainer.image:
        print(f"{'member':>28} landmarks: filled, left out of the graph, their x-y to the "
              f"nearest node (median, max), left out > {rows[0]['dropped_far_threshold']:g} "
              "from every node")
        for row in rows:
            print(f"{row['member']:>28} {row['landmarks_filled']:5d} {row['landmarks_dropped']:5d} "
                  f"{row['dropped_to_node_median']:6.2f} {row['dropped_to_node_max']:6.2f} "
                  f"{row['dropped_far']:5d}")
    print(f"{'member':>28} edges under_cutoff median_edge_d components largest sinks")
    for row in rows:
        print(f"{row['member']:>28} {row['edges']:5d} {row['edges_under_cutoff']:12.2f} "
              f"{row['median_edge_d']:13.1f} {row['components']:10d} "
              f"{row['largest_component']:7d} {row['sink_components']:5d}")
    def table(title, key, fmt="5.1f"):
        print(title)
        for row in rows:
            print(f"{row['member']:>28} " + " ".join(f"{v:{fmt}}" for v in row[key]))

    if probe_len:
        table("TemporalDist(start -> path cell) against path length "
              + " ".join(f"{v:g}" for v in probe_len)
              + "\n  (free-space maze geodesic from the origin: "
              + " ".join(f"{v:.1f}" for v in probe_geo) + ")", "probe_d")
        table("the same from psi(phi(o_0)) (the start's landmark: its heading and velocities)",
              "probe_d_landmark_start")
    table("TemporalDist(o_t -> o_{t+k}) on the last 64 buffer episodes (median of 512), k "
          + " ".join(f"{k:g}" for k in buffer_ks), "buffer_pair_d")
    table("the same over the pairs whose x-y lie farther apart than the goal radius (moving)",
          "buffer_pair_d_moving")
    table("share of such pairs", "buffer_pair_moving", "5.2f")
    table(f"their free-space maze geodesic (median over pairs farther than goal radius + 1 "
          f"apart along it; collision radius {radius:g})", "buffer_pair_geodesic")
    table("(d + 1) / (geodesic - goal radius) over those pairs, median: the point needs at least "
          "1 step a unit, so < 1 overrates the policy", "buffer_pair_steps_per_unit", "5.2f")
    table("share of those pairs read below that bound", "buffer_pair_below_bound", "5.2f")
    print(f"{'member':>28} node pairs (the graph's own nodes, mostly of different episodes): "
          "far pairs, their median geodesic, (d + 1) / (geodesic - goal radius) median, share "
          "below 1, rank correlation of d with the geodesic; and of the nodes' graph geodesic "
          "from the start (Eq. 5's top-k order) with their maze geodesic from the origin")
    for row in rows:
        print(f"{row['member']:>28} {row['node_pair_far_count']:5d} "
              f"{row['node_pair_geodesic']:6.2f} {row['node_pair_steps_per_unit']:6.2f} "
              f"{row['node_pair_below_bound']:6.2f} {row['node_pair_rank_corr']:6.2f} "
              f"{row['start_geodesic_rank_corr']:6.2f}")
    print(f"{'member':>28} excursion: last 64 episodes, random phase (median farthest x-y "
          "from the episode's start)")
    for row in rows:
        print(f"{row['member']:>28} {row['excursion_recent']:6.2f} {row['excursion_random']:6.2f}")
    if recut:
        print("the graphs rebuilt on the same nodes and critics with other cutoffs")
        print(f"{'member':>28} cutoff reach plan_ok plan_len edges under_cutoff components sinks")
        for row in recut:
            print(f"{row['member']:>28} {row['cutoff']:6g} {row['reachable']:5d} "
                  f"{str(row['plan_reachable']):>7} {row['plan_length']:8.1f} {row['edges']:5d} "
                  f"{row['edges_under_cutoff']:12.2f} {row['components']:10d} "
                  f"{row['sink_components']:5d}")


if __name__ == "__main__":
    main()
