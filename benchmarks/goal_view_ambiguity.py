"""How well does a goal image pin down the goal's place? Nearest rendered views in pixel space.

    python benchmarks/goal_view_ambiguity.py --env PointNMaze-Viz \
        --out benchmarks/results/goal_view_ambiguity_pointn_viz_cpu.json
    python benchmarks/goal_view_ambiguity.py --views 512 --queries 8      # quick

A -Viz agent only ever sees its goal as an image; its critics and the VQ-VAE that makes the
landmarks learn from the images the agent renders on its way. If the final goal's image looks
most like views of other places, the graph critic rates those places near the goal and the
codebook may give them the goal's code. This measures that ambiguity without any training, by
a proxy: ``--views`` states drawn uniformly over the free space (uniform heading) are rendered,
and for each query image the ``--k`` nearest views by the L2 distance of their pixels (also of
``--pool`` x ``--pool`` average-pooled pixels, closer to what a conv encoder keeps) are read off
by where they are: their maze geodesic to the query's place (``maze.free_space_geodesic``) and
the share of them within ``--near`` of it. Queries:

- ``goal_heading0``: the final goal as ``goal_heading: zero`` renders it (facing +x), one image;
- ``goal_random``: the final goal at ``--queries`` uniform headings (``goal_heading: random``);
- ``anywhere``: ``--queries`` states drawn like the views (how well one view localises in
  general), each against the views but itself.

Pixel distance is only a proxy for what a trained encoder separates; it says which views a
reconstruction-trained VQ-VAE must tell apart, not whether it does. CPU is enough.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.render_throughput import free_states  # noqa: E402
from benchmarks.results_io import save_results  # noqa: E402


def features(imgs: np.ndarray, pool: int) -> np.ndarray:
    """Flat float32 pixels, average-pooled to ``pool`` x ``pool`` if ``pool`` > 0."""
    x = imgs.astype(np.float32)
    if pool:
        n, s = x.shape[0], x.shape[1]
        if s % pool:
            raise ValueError(f"--pool: must divide the image side {s}, got {pool}")
        f = s // pool
        x = x.reshape(n, pool, f, pool, f, 3).mean(axis=(2, 4))
    return x.reshape(x.shape[0], -1)


def nearest(query: np.ndarray, views: np.ndarray, k: int, exclude: np.ndarray | None = None):
    """Indices (q, k) of the k views nearest to each query by squared L2."""
    d = (np.sum(query ** 2, 1)[:, None] - 2 * query @ views.T + np.sum(views ** 2, 1)[None])
    if exclude is not None:
        d[np.arange(len(query)), exclude] = np.inf
    return np.argsort(d, axis=1)[:, :k]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="PointNMaze-Viz")
    ap.add_argument("--views", type=int, default=8192)
    ap.add_argument("--queries", type=int, default=64)
    ap.add_argument("--k", type=int, default=16)
    ap.add_argument("--near", type=float, default=2.0, help="geodesic counted as the same place")
    ap.add_argument("--pool", type=int, default=8, help="pooled side for the second feature set")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    for name in ("views", "queries", "k"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: must be positive, got {getattr(args, name)}")
    if args.k >= args.views:
        raise ValueError(f"--k: must be below --views ({args.views}), got {args.k}")
    if not args.near > 0:
        raise ValueError(f"--near: must be positive, got {args.near}")

    import jax
    import envs_mjx
    from envs_mjx import maze as maze_lib
    from cqm_jax.config import is_image_env
    if not is_image_env(args.env):
        raise ValueError(f"--env: must be an image env (-Viz), got {args.env!r}")
    env = envs_mjx.make(args.env, physics=False)
    spec = env.inner.spec
    rng = np.random.default_rng(args.seed)
    render = jax.jit(env.render_state)

    def render_all(states, chunk=512):
        return np.concatenate([np.asarray(render(states[i:i + chunk]))
                               for i in range(0, len(states), chunk)])

    t0 = time.time()
    view_states = free_states(env, args.views, args.seed)
    views = render_all(view_states)
    goal_xy = np.asarray(env.final_goals[0, :2], np.float32)
    q_goal0 = np.asarray(env.final_goals[:1], np.float32)
    q_rand = np.repeat(q_goal0, args.queries, axis=0)
    q_rand[:, 2] = rng.uniform(-np.pi, np.pi, args.queries)
    q_any_idx = rng.choice(args.views, args.queries, replace=False)
    render_s = time.time() - t0
    print(f"{args.views} views rendered in {render_s:.1f} s")

    sets = {"goal_heading0": (q_goal0, render_all(q_goal0), None),
            "goal_random": (q_rand, render_all(q_rand), None),
            "anywhere": (view_states[q_any_idx], views[q_any_idx], q_any_idx)}
    rows = []
    for feat_name, pool in (("pixels", 0), (f"pooled{args.pool}", args.pool)):
        fv = features(views, pool)
        for qname, (qstates, qimgs, excl) in sets.items():
            idx = nearest(features(qimgs, pool), fv, args.k, excl)
            nb_xy = view_states[idx][..., :2]  # (q, k, 2)
            q_xy = np.broadcast_to(qstates[:, None, :2], nb_xy.shape)
            geo = maze_lib.free_space_geodesic(spec, q_xy.reshape(-1, 2),
                                               nb_xy.reshape(-1, 2)).reshape(idx.shape)
            start = maze_lib.free_space_geodesic(spec, np.zeros_like(nb_xy.reshape(-1, 2)),
                                                 nb_xy.reshape(-1, 2)).reshape(idx.shape)
            rows.append(dict(
                features=feat_name, query=qname, n_queries=int(len(qstates)), k=args.k,
                median_geodesic=float(np.median(geo)),
                mean_geodesic=float(np.mean(geo)),
                share_near=float(np.mean(geo <= args.near)),
                share_nearer_start=float(np.mean(start < geo)),
                nearest1_median_geodesic=float(np.median(geo[:, 0]))))
    geo_goal_start = float(maze_lib.free_space_geodesic(spec, np.zeros((1, 2), np.float32),
                                                        goal_xy[None])[0])
    print(f"| features | query | queries | median geodesic of the {args.k} nearest | "
          f"share within {args.near} | share nearer the start | nearest-1 median |")
    print("|---|---|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['features']} | {r['query']} | {r['n_queries']} | {r['median_geodesic']:.2f} | "
              f"{r['share_near']:.3f} | {r['share_nearer_start']:.3f} | "
              f"{r['nearest1_median_geodesic']:.2f} |")
    print(f"(start-to-goal geodesic {geo_goal_start:.2f}; {args.views} views, seed {args.seed})")
    save_results(args.out, rows, env=args.env, views=args.views, seed=args.seed, near=args.near,
                 pool=args.pool, start_goal_geodesic=geo_goal_start, render_s=render_s)


if __name__ == "__main__":
    main()
