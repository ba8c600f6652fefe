"""Whole-trainer speed: env steps/s and gradient updates/s against vmapped members.

    python benchmarks/trainer_speed.py --preset PointNMaze --seeds 1,4,16 --out $OUT/speed.json
    python benchmarks/trainer_speed.py --preset default --seeds 1,2 --chunks 1   # CPU check

For each member count it builds the trainer, compiles one chunk (timed apart), runs ``--chunks``
chunks after a warm-up chunk and reports env steps/s and agent updates/s per member and in
total, and the wall-time cost relative to one member. ``--set key=value`` overrides config
fields (e.g. ``--set updates_per_step=0.25``) to explore the speed knobs.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402


def trainers_by_members(base, counts):
    """(n, config, Trainer, stacked hparams) for each member count n of config ``base``, all
    on one env (component_speed.py uses it too)."""
    from cqm_jax import train
    from cqm_jax.trainer import make_train

    env = train.make_env(base)
    for n in counts:
        cfg = base.replace(seeds=n)
        yield n, cfg, make_train(cfg, env), train.members_of(cfg, {})[1]


def compiled_chunk(tr, hp, key):
    """``(compiled train_chunk, initial state, placed hparams, lower + compile seconds)`` of
    trainer ``tr`` as ``train.run`` builds them (``sharding.shard_train``)."""
    from cqm_jax import sharding

    init_fn, chunk_fn, hp, _, _ = sharding.shard_train(tr, key, hp)
    state = init_fn(key, hp)
    t = time.perf_counter()
    compiled = chunk_fn.lower(state, hp).compile()
    return compiled, state, hp, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="PointNMaze")
    ap.add_argument("--seeds", default="1,4,16")
    ap.add_argument("--chunks", type=int, default=2)
    ap.add_argument("--iters-per-chunk", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    import jax

    from cqm_jax import config

    overrides = dict(kv.split("=", 1) for kv in args.set)
    base = config.from_dict({**overrides, "iters_per_chunk": args.iters_per_chunk},
                            config.load_preset(args.preset))
    rows = []
    for n, cfg, tr, hp in trainers_by_members(base, [int(s) for s in args.seeds.split(",")]):
        compiled, state, hp, compile_s = compiled_chunk(tr, hp, jax.random.key(0))
        state, met = compiled(state, hp)  # warm-up (first buffer fill, random phase)
        jax.block_until_ready(met)
        t = time.perf_counter()
        for _ in range(args.chunks):
            state, met = compiled(state, hp)
        jax.block_until_ready(met)
        dt = time.perf_counter() - t
        iters = args.chunks * cfg.iters_per_chunk
        steps = iters * tr.sizes["steps_per_iter"]
        ups = iters * tr.sizes["updates_per_iter"]
        rows.append(dict(members=n, compile_s=compile_s, seconds=dt,
                         env_steps_per_s_member=steps / dt, env_steps_per_s_total=n * steps / dt,
                         updates_per_s_member=ups / dt, updates_per_s_total=n * ups / dt))
        r = rows[-1]
        # same chunk, more members; relative to the first row measured (1 member only when the
        # --seeds list starts at 1)
        r["cost_vs_first"] = r["seconds"] / rows[0]["seconds"]
        r["first_members"] = rows[0]["members"]
        print(f"members {n:3d}: compile {compile_s:6.1f}s  {r['env_steps_per_s_total']:10,.0f} env "
              f"steps/s total  {r['updates_per_s_member']:8,.0f} updates/s per member", flush=True)
        save_results(args.out, rows, preset=args.preset, overrides=overrides, complete=False)
    print("\n| members | env steps/s (total) | updates/s per member | updates/s total | "
          f"cost vs {rows[0]['members']} | compile s |\n|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['members']} | {r['env_steps_per_s_total']:,.0f} | {r['updates_per_s_member']:,.0f} "
              f"| {r['updates_per_s_total']:,.0f} | {r['cost_vs_first']:.2f} | {r['compile_s']:.0f} |")
    save_results(args.out, rows, preset=args.preset, overrides=overrides,
                 sizes=dict(tr.sizes), complete=True)  # sizes do not depend on members

if __name__ == "__main__":
    main()
