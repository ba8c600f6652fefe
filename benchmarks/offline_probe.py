"""Offline probe: can the agent learn to reach goals, and its graph critic temporal distances,
from a fixed set of random-action episodes? Curriculum, graph and VQ-VAE left out.

Why (issue #8): the PointNMaze-Viz runs never reached the final goal, and on a small CPU copy
the learnt policy moved no farther than random actions (session 40). This asks whether the image agent's own learning
(encoders trained by the TD losses) is the bottleneck, apart from exploration: the same data,
the same number of updates, a state agent and an image agent side by side.

One run of this script, for one config (the train CLI's flags; ``--preset`` and overrides):
1. ``--episodes`` random-action episodes (``num_envs`` at a time; the trainer's random phase)
   into the replay buffer;
2. ``--updates`` agent updates (agent critic, actor, graph critic: HER ratios 0.8 / 1.0, the
   trainer's ``update_steps``), and every ``--eval-every`` updates:
   - **reach**: the deterministic policy from fresh resets towards goals that the random
     episodes visited (states at random steps of stored episodes: their images for image
     envs), ``--eval-goals`` of them; success (the env's test at the last step, and at any
     step) binned by the goal's x-y distance from the start;
   - **distance**: the graph critic's TemporalDist(o_t -> o_{t+k}) over stored episode pairs
     k steps apart (median per k) and its Spearman rank correlation with k;
   - **maze check** (session 46): those pairs against their free-space maze geodesic, as
     ``inspect_run.geodesic_check`` reads a run's buffer (pairs farther than goal radius + 1:
     median ``(d + 1) / (geodesic - goal_radius)``, share below 1), and the same figures and the
     Spearman rank correlation with the geodesic over ``--cross-pairs`` pairs whose two ends come
     from *different* episodes (``inspect_run.node_pair_check``'s measure; the graph's landmark
     pairs are mostly such pairs, which HER's future goals never train on). A critic that reads
     cross pairs far shorter than within-episode pairs of the same geodesic compresses the
     graph;
   - **graph check** (session 46): ``--graph-nodes`` stored observations (drawn once) as the
     landmarks of ``graph.build_graph`` (the run's cutoff), with ``graph_hop_cost`` 0 and 1,
     the start the first observation of a stored episode; per hop cost the largest finite
     geodesic from the start, the Spearman rank correlation of the graph geodesic from the
     start with the maze geodesic from it, the median maze geodesic of Eq. 5's top-k nodes
     (the ``--top-k`` farthest by graph geodesic) against that of the top-k by maze geodesic,
     and the edge count. A critic that reads pairs less than a step apart as 0 (as the graph
     critic's reach-terminal target teaches it) makes a chain of such hops cost nothing at hop
     cost 0, so a dense set of landmarks collapses the geodesics from the start;
3. with ``--policy-updates`` U > 0 (session 46), a second phase of U updates that adds the
   agent's own episodes: before each chunk, ``--policy-rounds`` rounds of ``num_envs``
   episodes with the exploring policy towards goals at stored random-episode states (near
   goals, as the -Viz curricula's were), into the same buffer. Once the policy reaches such
   goals it stays at them for the rest of the episode, as the -Viz runs' agents did (63-72 %
   of their buffer pairs 128 steps apart had not moved): does that data compress the critic's
   cross-episode distances? Evaluations go on every ``--eval-every`` updates, on the same
   goals and pairs; rows of this phase carry ``phase`` "policy" and ``policy_stay``, the share
   of the new episodes' pairs 128 steps apart (the longest gap) within the goal radius of each
   other (``inspect_run``'s pairs that did not move);
4. prints a table and writes ``--out`` (JSON: config, per-evaluation rows).

    python benchmarks/offline_probe.py --preset default --out /tmp/probe_state.json
    python benchmarks/offline_probe.py --preset PointNMaze-Viz --image-size 32 \
        --hidden 128,128 --batch-size 128 --encoder-filters 16 --encoder-strides 2,2,2 \
        --out /tmp/probe_viz.json

The probe's own flags: --episodes, --updates, --eval-every, --eval-goals, --chunk, --out,
--probe-seed, --camera, --env-kw, --cross-pairs, --graph-nodes, --policy-updates,
--policy-rounds. Everything else goes to the train CLI's parser (``python -m cqm_jax.train -h``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from cqm_jax import config as config_lib  # noqa: E402
from cqm_jax import train as train_lib  # noqa: E402
from cqm_jax.baseline import is_image_env  # noqa: E402
from cqm_jax import graph as graph_lib  # noqa: E402
from cqm_jax.trainer import hparams_from_config, make_train  # noqa: E402
from envs_mjx import maze as maze_lib  # noqa: E402
from envs_mjx import point as point_lib  # noqa: E402
from inspect_run import geodesic_check, pair_geodesics, rank_corr  # noqa: E402

GAPS = (1, 2, 4, 8, 16, 32, 64, 128)  # those up to the horizon
ENV_KW = ("fov_deg", "tilt_deg", "camera_height")
BINS = ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 6.0), (6.0, 100.0))


def parse(argv):
    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--episodes", type=int, default=320)
    own.add_argument("--updates", type=int, default=20000)
    own.add_argument("--eval-every", type=int, default=5000)
    own.add_argument("--eval-goals", type=int, default=256)
    own.add_argument("--chunk", type=int, default=500)
    own.add_argument("--probe-seed", type=int, default=0)
    own.add_argument("--graph-nodes", type=int, default=128,
                     help="landmarks (stored observations) of the graph check")
    own.add_argument("--policy-updates", type=int, default=0,
                     help="a second phase of updates with the agent's own episodes added "
                          "(0: none)")
    own.add_argument("--policy-rounds", type=int, default=1,
                     help="rounds of num_envs policy episodes collected before each chunk of "
                          "the policy phase")
    own.add_argument("--cross-pairs", type=int, default=1024,
                     help="pairs of observations from two different stored episodes for the "
                          "maze check")
    own.add_argument("--out", default=None)
    own.add_argument("--camera", choices=("preset", "topdown"), default="preset",
                     help="image envs: 'topdown' swaps the preset's camera for a top-down one "
                          "(point drawn as PointSpiralMaze-Viz draws it: sphere 1.0, arrow 2), "
                          "to tell the view's information from the agent's learning")
    own.add_argument("--env-kw", action="append", default=[], metavar="NAME=NUMBER",
                     help="image envs: a camera setting of envs_mjx.vision.VisionPointMazeEnv "
                          "(fov_deg, tilt_deg, camera_height), repeatable")
    args, rest = own.parse_known_args(argv)
    for name in ("episodes", "updates", "eval_every", "eval_goals", "chunk", "cross_pairs",
                 "graph_nodes"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    for name in ("policy_updates", "policy_rounds"):
        if getattr(args, name) < 0:
            raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if args.policy_updates % args.chunk:
        raise ValueError(f"--policy-updates ({args.policy_updates}) must be a multiple of "
                         f"--chunk ({args.chunk})")
    if args.updates % args.chunk or args.eval_every % args.chunk:
        raise ValueError(f"--updates ({args.updates}) and --eval-every ({args.eval_every}) "
                         f"must be multiples of --chunk ({args.chunk})")
    env_kw = {}
    for item in args.env_kw:
        name, _, value = item.partition("=")
        if name not in ENV_KW:
            raise ValueError(f"--env-kw: name must be one of {ENV_KW}, got {item!r}")
        try:
            env_kw[name] = float(value)
        except ValueError:
            raise ValueError(f"--env-kw: {name} needs a number, got {item!r}") from None
    args.env_kw = env_kw
    targs = train_lib.build_parser().parse_args(rest)
    return args, train_lib.resolve_config(targs)


def _fmt(x):
    return "-" if x is None else f"{x:.2f}"


def spearman(a, b):
    """Spearman's rho with tied values given their average rank (the gaps repeat 64 times
    each); sessions before 42 ranked ties in arbitrary order, which read rho low."""
    return float(scipy.stats.spearmanr(a, b).statistic)


def cross_episode_pairs(rng, n_ep: int, h: int, n: int):
    """``n`` pairs of (episode, step) indices, (2, n) each: the episodes of a pair differ
    (uniform over the other ``n_ep - 1``), the steps uniform in [0, h]."""
    if n_ep < 2:
        raise ValueError(f"the maze check's cross-episode pairs need >= 2 stored episodes, "
                         f"got {n_ep}")
    ce = rng.integers(0, n_ep, (2, n))
    ce[1] = (ce[0] + rng.integers(1, n_ep, n)) % n_ep
    return ce, rng.integers(0, h + 1, (2, n))


def to_candidate_order(graph, values):
    """Per-node ``values`` (N,) of a ``build_graph`` graph built without ``cand_codes``, put
    back in the candidates' order: the sparsification orders the nodes, and ``node_code`` is
    then each node's candidate index. Candidates that are no node get inf."""
    n = values.shape[0]
    slot = jnp.where(graph.node_mask, graph.node_code, n)
    return jnp.full(n, jnp.inf, values.dtype).at[slot].set(values, mode="drop")


def main(argv=None):
    args, cfg = parse(sys.argv[1:] if argv is None else argv)
    kw = dict(args.env_kw)
    if args.camera == "topdown":
        kw.update(camera="topdown", sphere_radius=1.0, arrow_scale=2.0)
    if kw and not config_lib.is_image_env(cfg.env):
        raise ValueError(f"--camera / --env-kw: {cfg.env!r} is not an image env")
    env = train_lib.make_env(cfg, **kw)
    trainer = make_train(cfg, env, n_members=1)
    base, agent, buffer = trainer.baseline, trainer.agent, trainer.buffer
    image = is_image_env(env)
    hp = hparams_from_config(cfg)
    n_env, h = cfg.num_envs, env.horizon
    n_rounds = -(-args.episodes // n_env)
    if n_rounds * n_env > buffer.n_episodes:
        raise ValueError(f"--episodes {args.episodes}: the buffer holds {buffer.n_episodes} "
                         f"episodes (--buffer-size {cfg.buffer_size})")
    n_policy = (args.policy_updates // args.chunk) * args.policy_rounds * n_env
    if (n_rounds * n_env + n_policy) > buffer.n_episodes:
        raise ValueError(f"--policy-updates {args.policy_updates} with --policy-rounds "
                         f"{args.policy_rounds}: {n_rounds * n_env} random and {n_policy} policy "
                         f"episodes, the buffer holds {buffer.n_episodes} "
                         f"(--buffer-size {cfg.buffer_size})")
    key = jax.random.PRNGKey(args.probe_seed)
    k_agent, k_data, k_train, k_eval = jax.random.split(key, 4)
    agent_state, buf = agent.init(k_agent), buffer.init()

    @jax.jit
    def collect(agent_state, buf, k):
        ro = base.rollout(agent_state, k, hp, random_actions=True)
        return agent.observe(agent_state, ro.obs, hp), base.store(buf, ro)

    t0 = time.time()
    for i in range(n_rounds):
        agent_state, buf = collect(agent_state, buf, jax.random.fold_in(k_data, i))
    jax.block_until_ready(buf)
    print(f"[probe] {n_rounds * n_env} random episodes ({n_rounds * n_env * h:,} env steps) "
          f"in {time.time() - t0:.1f} s", flush=True)
    states_all = buf.states if image else buf.obs  # (n, H+1, s)
    n_ep = int(buf.size)

    @jax.jit
    def train_chunk(agent_state, buf, k, first):
        return base.update_steps(agent_state, buf, k, hp, args.chunk, cfg.batch_size,
                                 first_step=first)

    # evaluation goals: states at uniform steps 1..H of uniform stored episodes
    rng = np.random.default_rng(args.probe_seed)
    ge = rng.integers(0, n_ep, args.eval_goals)
    gt = rng.integers(1, h + 1, args.eval_goals)
    goal_states = jnp.asarray(np.asarray(states_all)[ge, gt])

    @jax.jit
    def collect_policy(agent_state, buf, k):
        """num_envs exploring episodes towards goals at uniform stored random-episode states;
        returns the share of their (t, t + gap) pairs, gap the longest probe gap, whose x-y
        lie within the goal radius (``inspect_run``'s pairs that did not move)."""
        k_e, k_t, k_r = jax.random.split(k, 3)
        ge_ = jax.random.randint(k_e, (n_env,), 0, n_ep)
        gt_ = jax.random.randint(k_t, (n_env,), 1, h + 1)
        ro = base.rollout(agent_state, k_r, hp, random_actions=False, explore=True,
                          reset_goals=states_all[ge_, gt_])
        st = ro.states if image else ro.obs
        xy_r = env.xy(st)
        g = gap_list[-1]
        stay = jnp.mean(jnp.linalg.norm(xy_r[:, g:] - xy_r[:, :-g], axis=-1) <= env.goal_radius)
        return agent.observe(agent_state, ro.obs, hp), base.store(buf, ro), stay

    @jax.jit
    def reach(agent_state, k):
        ro = base.rollout(agent_state, k, hp, random_actions=False, explore=False,
                          reset_goals=goal_states)
        obs, goal = ro.test_obs(), ro.test_goal()
        start_d = jnp.linalg.norm(env.xy(obs[:, 0]) - env.xy(goal), axis=-1)
        final_d = jnp.linalg.norm(env.xy(obs[:, -1]) - env.xy(goal), axis=-1)
        return ro.reached[:, -1], jnp.any(ro.reached, 1), start_d, final_d

    # distance pairs: 64 per gap from uniform stored episodes
    n_pairs = 64
    gap_list = [g for g in GAPS if g <= h]
    pe = rng.integers(0, n_ep, (len(gap_list), n_pairs))
    pt = np.stack([rng.integers(0, h + 1 - g, n_pairs) for g in gap_list])
    gaps = np.broadcast_to(np.asarray(gap_list)[:, None], pt.shape)
    obs_np = buf.obs
    o_i = obs_np[pe, pt]
    o_j = obs_np[pe, pt + gaps]
    xy = np.asarray(env.xy(states_all))
    xy_d = np.linalg.norm(xy[pe, pt] - xy[pe, pt + gaps], axis=-1)

    # the maze check: within-episode pairs (the gaps above) and cross-episode pairs
    pair_xy = np.stack([xy[pe, pt], xy[pe, pt + gaps]], axis=2)  # (K, P, 2, 2)
    ce, ct = cross_episode_pairs(rng, n_ep, h, args.cross_pairs)
    c_i, c_j = obs_np[ce[0], ct[0]], obs_np[ce[1], ct[1]]
    cross_xy = np.stack([xy[ce[0], ct[0]], xy[ce[1], ct[1]]], axis=1)[None]  # (1, P, 2, 2)
    spec = env.spec
    radius = point_lib.AGENT_RADIUS
    cross_geo = maze_lib.free_space_geodesic(spec, cross_xy[0, :, 0], cross_xy[0, :, 1], radius)
    # the within-episode pairs' geodesics, once: the pairs are fixed for the run
    pair_geo = pair_geodesics(pair_xy, spec, radius)
    cross_euc = np.linalg.norm(cross_xy[0, :, 0] - cross_xy[0, :, 1], axis=-1)
    geo_bins = ((0.0, 1.4), (1.4, 3.0), (3.0, 5.0), (5.0, 8.0), (8.0, 100.0))
    geo_bin_masks = [(cross_geo >= lo) & (cross_geo < hi) for lo, hi in geo_bins]

    # the graph check: landmarks at stored observations, the start at a stored first one
    gn = args.graph_nodes
    if cfg.top_k > gn:
        raise ValueError(f"--graph-nodes {gn}: Eq. 5's top-k ({cfg.top_k}) needs at least as "
                         f"many landmarks")
    gsel = (rng.integers(0, n_ep, gn), rng.integers(0, h + 1, gn))
    node_obs, node_xy = obs_np[gsel], xy[gsel]
    start_obs, start_xy = obs_np[0, 0], xy[0, 0]
    node_geo = maze_lib.free_space_geodesic(spec, np.broadcast_to(start_xy, node_xy.shape),
                                            node_xy, radius)
    ideal_top = float(np.median(np.sort(node_geo[np.isfinite(node_geo)])[-cfg.top_k:]))

    @jax.jit
    def graph_geodesics(agent_state):
        emb = agent.embed(agent_state, node_obs)
        e0 = agent.embed(agent_state, start_obs)
        dist = lambda a, b: agent.distance_from_embeddings(agent_state, a, b)
        pair = lambda a, b: dist(a[:, None], b[None])
        out = []
        for hop in (0.0, 1.0):
            g = graph_lib.build_graph(emb, jnp.ones(gn, bool), pair, max_nodes=gn,
                                      cutoff=cfg.cutoff, hop_cost=hop,
                                      min_separation=cfg.landmark_min_separation)
            # the sparsification orders the nodes; node_code is each one's candidate index
            geo = graph_lib.geodesic_from_start(g, e0, dist, True, hop)
            out.append((to_candidate_order(g, geo), jnp.sum(jnp.isfinite(g.edge_dist))))
        return out, dist(e0[None], emb)

    def graph_check(agent_state):
        per_hop, direct = graph_geodesics(agent_state)
        direct = np.asarray(direct, np.float64)
        res = {"ideal_top_k_maze_geodesic": ideal_top,
               "direct": {"max": float(direct.max()), "rank_corr": rank_corr(direct, node_geo),
                          "top_k_maze_geodesic": float(np.median(
                              node_geo[np.argsort(direct)[-cfg.top_k:]]))}}
        for hop, (geo, edges) in zip((0, 1), per_hop):
            geo = np.asarray(geo, np.float64)
            fin = np.isfinite(geo)
            top = np.argsort(np.where(fin, geo, -np.inf))[-cfg.top_k:]
            res[f"hop{hop}"] = {
                "max_geodesic": float(geo[fin].max()) if fin.any() else None,
                "reachable": int(fin.sum()), "edges": int(edges),
                "rank_corr": rank_corr(geo, node_geo),
                "top_k_maze_geodesic": float(np.median(node_geo[top]))}
        return res

    @jax.jit
    def distances(agent_state):
        return agent.temporal_distance(agent_state, o_i, o_j)

    @jax.jit
    def cross_distances(agent_state):
        return agent.temporal_distance(agent_state, c_i, c_j)

    def maze_check(d, cd):
        within = geodesic_check(d, pair_xy, spec, env.goal_radius, radius, geo=pair_geo)
        cross = {k: v[0] for k, v in geodesic_check(cd[None], cross_xy, spec, env.goal_radius,
                                                    radius, geo=cross_geo[None]).items()}
        cross["rank_corr"] = rank_corr(cd, cross_geo)
        cross["median_td_by_geodesic"] = [
            {"lo": lo, "hi": hi, "n": int(m.sum()),
             "td": float(np.median(cd[m])) if m.any() else None}
            for (lo, hi), m in zip(geo_bins, geo_bin_masks)]
        # pairs round a wall: the geodesic at least twice the straight line
        wall = np.isfinite(cross_geo) & (cross_geo > 2 * cross_euc) & (cross_geo > env.goal_radius + 1)
        cross["walled_count"] = int(wall.sum())
        cross["walled_ratio"] = (float(np.median((cd[wall] + 1) / (cross_geo[wall] - env.goal_radius)))
                                 if wall.any() else None)
        return {"within_ratio": within["ratio"], "within_below": within["below"],
                "within_count": within["count"], "within_geodesic": within["geodesic"],
                "cross": cross}

    rows = []

    def evaluate(n_upd, metrics, train_s):
        succ, succ_any, sd, fd = (np.asarray(x) for x in reach(agent_state,
                                                               jax.random.fold_in(k_eval, n_upd)))
        d = np.asarray(distances(agent_state))
        cd = np.asarray(cross_distances(agent_state))
        mc = maze_check(d, cd)
        gc = graph_check(agent_state)
        row = {"updates": n_upd, "phase": "random", "train_s": round(train_s, 1),
               "success": float(succ.mean()), "success_any": float(succ_any.mean()),
               "final_distance": float(fd.mean()), "start_distance": float(sd.mean()),
               "bins": [], "median_td_by_gap": {str(g): float(np.median(d[i]))
                                                for i, g in enumerate(gap_list)},
               "spearman_td_gap": spearman(d.ravel(), gaps.ravel()),
               "spearman_td_xy": spearman(d.ravel(), xy_d.ravel()),
               "maze_check": mc, "graph_check": gc,
               **{k: float(v) for k, v in (metrics or {}).items()}}
        for lo, hi in BINS:
            m = (sd >= lo) & (sd < hi)
            row["bins"].append({"lo": lo, "hi": hi, "n": int(m.sum()),
                                "success": float(succ[m].mean()) if m.any() else None,
                                "success_any": float(succ_any[m].mean()) if m.any() else None})
        rows.append(row)
        b = " ".join(f"{r['lo']:g}-{r['hi']:g}:{_fmt(r['success'])}({r['n']})"
                     for r in row["bins"])
        td = " ".join(f"{g}:{row['median_td_by_gap'][str(g)]:.1f}" for g in gap_list)
        print(f"[probe] updates {n_upd:>6} ({train_s:6.0f} s) success {row['success']:.2f} "
              f"any {row['success_any']:.2f} final_d {row['final_distance']:.2f} | by start-goal "
              f"distance {b} | median TD by gap {td} | rho(gap) {row['spearman_td_gap']:.2f} "
              f"rho(xy) {row['spearman_td_xy']:.2f}", flush=True)
        cr = mc["cross"]
        wr = [r for r, c in zip(mc["within_ratio"], mc["within_count"]) if c]
        tdg = " ".join(f"{b['lo']:g}-{b['hi']:g}:{_fmt(b['td'])}({b['n']})"
                       for b in cr["median_td_by_geodesic"])
        print(f"[probe]   maze check: within-episode (d+1)/(geo-r) by gap "
              f"{' '.join(f'{r:.2f}' for r in wr)} | cross-episode ratio {_fmt(cr['ratio'])} "
              f"below {_fmt(cr['below'])} (n {cr['count']}) rho(geo) {_fmt(cr['rank_corr'])} "
              f"walled {_fmt(cr['walled_ratio'])} (n {cr['walled_count']}) | cross median TD by "
              f"geodesic {tdg}", flush=True)
        print("[probe]   graph check (" + f"{gn} landmarks): " + " | ".join(
            f"hop cost {hop}: max geodesic from the start {_fmt(gc[f'hop{hop}']['max_geodesic'])}, "
            f"rho(maze) {_fmt(gc[f'hop{hop}']['rank_corr'])}, top-{cfg.top_k}'s maze geodesic "
            f"{_fmt(gc[f'hop{hop}']['top_k_maze_geodesic'])}, {gc[f'hop{hop}']['edges']} edges"
            for hop in (0, 1)) + f" | direct from the start: max {_fmt(gc['direct']['max'])}, "
            f"rho(maze) {_fmt(gc['direct']['rank_corr'])}, top-{cfg.top_k}'s maze geodesic "
            f"{_fmt(gc['direct']['top_k_maze_geodesic'])} | the maze's own top-{cfg.top_k} "
            f"{_fmt(gc['ideal_top_k_maze_geodesic'])}", flush=True)

    evaluate(0, None, 0.0)
    t_train, done = 0.0, 0
    total = args.updates + args.policy_updates
    k_pol, stays = jax.random.fold_in(k_data, 10 ** 6), []
    while done < total:
        policy = done >= args.updates  # the policy phase: the agent's episodes join first
        for r in range(args.policy_rounds if policy else 0):
            agent_state, buf, stay = collect_policy(agent_state, buf,
                                                    jax.random.fold_in(k_pol, done * 97 + r))
            stays.append(float(stay))
        t0 = time.time()
        agent_state, met = train_chunk(agent_state, buf, jax.random.fold_in(k_train, done),
                                       jnp.int32(done))
        jax.block_until_ready(agent_state)
        t_train += time.time() - t0
        done += args.chunk
        if done % args.eval_every == 0 or (policy and done == total):
            evaluate(done, {k: met[k] for k in ("critic_loss", "graph_critic_loss", "q_mean")
                            if k in met}, t_train)
            if policy:
                rows[-1].update(phase="policy", policy_stay=float(np.mean(stays)),
                                policy_episodes=len(stays) * n_env)
                stays = []
                print(f"[probe]   policy phase: {rows[-1]['policy_episodes']} new episodes "
                      f"since the last evaluation, share of their pairs {gap_list[-1]} steps "
                      f"apart within the goal radius {rows[-1]['policy_stay']:.2f}", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"config": {k: (list(v) if isinstance(v, tuple) else v)
                                  for k, v in vars(cfg).items()},
                       "probe": vars(args), "image": image, "episodes": n_ep,
                       "camera": str(getattr(env, "camera", None)),
                       "rows": rows}, f, indent=1, default=str)
    return rows


if __name__ == "__main__":
    main()
