"""World-model costs per rebuild: graph rebuild, Floyd-Warshall, planning, alpha; 1/4/16 seeds.

Benchmarks (each ``jax.jit(jax.vmap(...))`` over seeds; warm-up call excluded; median of
``--repeats`` timed calls, each ended by ``block_until_ready``):
  rebuild_codes   decode the 128 VQ codes, farthest-point (dense, 128 candidates) to a 300-slot
                  graph, 300 x 300 TemporalDist with the real graph critic of
                  ``cqm_jax.agents`` (TD3, 3 x 256; a 3 x 256 MLP stand-in if agents.py is
                  missing), edge rule, Floyd-Warshall
  rebuild_replay  the replay-landmark ablation: 2,000 candidates -> 300 nodes (rows on demand)
  floyd_warshall  Floyd-Warshall alone on a 300-node graph
  plan_envs       plan_path for ``--envs`` envs per seed (once per episode in the trainer)
  alpha           kde_kl of 10,000 final-goal vs 10,000 achieved samples + mixture_alpha

Usage:
  python benchmarks/world_model_bench.py --quick --out benchmarks/results/world_model_cpu.json
  python benchmarks/world_model_bench.py --out $OUT/world_model_h100.json      # on a GPU
Prints a Markdown table and writes the JSON to ``--out``.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import sys
import time
from functools import partial

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from cqm_jax import curriculum, graph  # noqa: E402
from cqm_jax.vqvae import make_vqvae  # noqa: E402


def make_distance(obs_size: int):
    """(init(key) -> params, pairwise(params, a, b), dist(params, a, b), source name)."""
    try:
        from cqm_jax.agents import make_agent
        low = -np.ones(2, np.float32)
        agent = make_agent("td3", obs_size, 2, low, -low)
        return (agent.init, agent.pairwise_temporal_distance, agent.temporal_distance,
                "cqm_jax.agents TD3 graph critic (3 x 256)")
    except ImportError:
        import flax.linen as nn

        class Critic(nn.Module):
            @nn.compact
            def __call__(self, a, b):
                x = jnp.concatenate([a, b], -1)
                for _ in range(3):
                    x = nn.relu(nn.Dense(256)(x))
                q = -jax.nn.softplus(nn.Dense(2)(x)).min(-1)
                return jnp.maximum(jnp.log(jnp.clip(1 + 0.01 * q, 1e-6, 1.0)) / np.log(0.99), 0.0)

        net = Critic()
        init = lambda key: net.init(key, jnp.zeros((1, obs_size)), jnp.zeros((1, obs_size)))

        def dist(p, a, b):
            lead = jnp.broadcast_shapes(a.shape[:-1], b.shape[:-1])
            return net.apply(p, jnp.broadcast_to(a, lead + a.shape[-1:]),
                             jnp.broadcast_to(b, lead + b.shape[-1:]))

        pairwise = lambda p, a, b: dist(p, a[:, None, :], b[None, :, :])
        return init, pairwise, dist, "stand-in MLP critic (3 x 256)"


def timed(fn, args, repeats: int):
    out = fn(*args)
    jax.block_until_ready(out)  # compile + warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times), min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="path of the JSON result")
    ap.add_argument("--quick", action="store_true", help="small sizes, for a CPU check")
    ap.add_argument("--seeds", type=int, nargs="+", default=None)
    ap.add_argument("--obs-size", type=int, default=6, help="6 point, 29 ant")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--envs", type=int, default=None, help="envs per seed for plan_envs")
    args = ap.parse_args()
    q = args.quick
    seeds = args.seeds or ([1, 2] if q else [1, 4, 16])
    nodes, codes = (64, 32) if q else (300, 128)
    n_replay, n_kde = (600, 1000) if q else (2000, 10000)  # > graph.DENSE_FPS_MAX: rows
    envs = args.envs or (8 if q else 256)
    obs = args.obs_size
    for name, v in (("obs-size", obs), ("repeats", args.repeats), ("envs", envs)):
        if v < 1:
            raise ValueError(f"--{name} must be >= 1, got {v}")
    if any(s < 1 for s in seeds):
        raise ValueError(f"--seeds must be >= 1, got {seeds}")

    dist_init, pairwise, dist, source = make_distance(obs)
    vq = make_vqvae(obs, num_codes=codes)
    cutoff = jnp.float32(10.0)

    def rebuild_codes(p, vq_state):
        cands = vq.decode_codes(vq_state)
        return graph.build_graph(cands, jnp.ones(codes, bool), partial(pairwise, p), nodes, cutoff,
                                 cand_codes=jnp.arange(codes))

    def rebuild_replay(p, cands):
        return graph.build_graph(cands, jnp.ones(n_replay, bool), partial(pairwise, p), nodes,
                                 cutoff)

    def plan_envs(p, g, starts, goals):
        f = lambda s, t: graph.plan_path(g, s, t, partial(dist, p), 16)
        return jax.vmap(f)(starts, goals)

    def alpha(goals, achieved):
        return curriculum.mixture_alpha(curriculum.kde_kl(goals, achieved, 0.1), -20.0, 1.0)

    rows = []
    for n_seeds in seeds:
        keys = jax.random.split(jax.random.PRNGKey(0), n_seeds)
        k = jax.random.split(jax.random.PRNGKey(1), 6)
        params = jax.jit(jax.vmap(dist_init))(keys)
        vq_state = jax.jit(jax.vmap(vq.init))(keys)
        scale = jnp.array([10.0, 10.0] + [1.0] * (obs - 2))[:obs]
        cands = jax.random.normal(k[0], (n_seeds, n_replay, obs)) * scale
        fw_in = jnp.where(jax.random.uniform(k[1], (n_seeds, nodes, nodes)) < 0.05,
                          jax.random.uniform(k[2], (n_seeds, nodes, nodes), maxval=10.0), jnp.inf)
        starts = jax.random.normal(k[3], (n_seeds, envs, obs)) * scale
        goals = jax.random.normal(k[4], (n_seeds, envs, obs)) * scale
        kde_g = jax.random.normal(k[5], (n_seeds, n_kde, obs)) * 0.5
        kde_a = jax.random.normal(k[0], (n_seeds, n_kde, obs)) * scale
        g = jax.jit(jax.vmap(rebuild_replay))(params, cands)
        cases = [
            ("rebuild_codes", jax.jit(jax.vmap(rebuild_codes)), (params, vq_state)),
            ("rebuild_replay", jax.jit(jax.vmap(rebuild_replay)), (params, cands)),
            ("floyd_warshall", jax.jit(jax.vmap(graph.floyd_warshall)), (fw_in,)),
            ("plan_envs", jax.jit(jax.vmap(plan_envs)), (params, g, starts, goals)),
            ("alpha", jax.jit(jax.vmap(alpha)), (kde_g, kde_a)),
        ]
        for name, fn, fargs in cases:
            med, best = timed(fn, fargs, args.repeats)
            rows.append({"bench": name, "seeds": n_seeds, "ms_median": med, "ms_min": best,
                         "ms_per_seed": med / n_seeds})
            print(f"{name:15s} seeds={n_seeds:3d}  {med:9.2f} ms  (min {best:.2f})", flush=True)

    dev = jax.devices()[0]
    result = {
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "device": f"{dev.platform}: {getattr(dev, 'device_kind', '')}",
        "jax": jax.__version__, "python": platform.python_version(), "quick": q,
        "distance": source,
        "sizes": {"max_nodes": nodes, "codes": codes, "replay_candidates": n_replay,
                  "kde_samples": n_kde, "obs_size": obs, "envs_per_seed": envs,
                  "max_waypoints": 16},
        "results": rows,
    }
    print("\n| bench | " + " | ".join(f"{s} seed(s), ms" for s in seeds) + " |")
    print("|---|" + "---:|" * len(seeds))
    for name in dict.fromkeys(r["bench"] for r in rows):
        cells = [f"{r['ms_median']:.2f}" for r in rows if r["bench"] == name]
        print(f"| {name} | " + " | ".join(cells) + " |")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=2)
    print(f"\nwrote {args.out}  ({result['device']}, distance: {source})")


if __name__ == "__main__":
    main()
