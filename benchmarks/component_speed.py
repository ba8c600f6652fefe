"""Where a CQM iteration's time goes: each piece of ``Trainer.iteration`` timed on its own.

    python benchmarks/component_speed.py --preset PointNMaze --members 1,4,16 --out $OUT/c.json
    python benchmarks/component_speed.py --preset default --members 1,2 --steps 20   # CPU check

Pieces, each jitted and vmapped over members, timed after a warm-up (median of ``--repeats``):

- ``loop``: a ``lax.scan`` of ``--steps`` trivial steps (the cost of one loop iteration);
- ``loop_cond``: the same with an unbatched ``lax.cond`` in each step;
- ``agent_cond``: ``--steps`` agent updates (two HER batches each) with the actor and target
  schedules as real branches (an unbatched update count, what the trainer does);
- ``agent_select``: the same with a batched count, so ``vmap`` turns both conds into selects
  (actor and Polyak computed every step, one result kept);
- ``agent_unrolled``: the same as blocks of ``actor_every`` updates, the first with the actor
  (fixed at trace time: no cond, no wasted actor step; the Polyak step a select);
- ``vq``: ``--steps`` VQ-VAE updates on recent observations;
- ``rollout``: one episode of a member's E training and E evaluation envs in one scan, as the
  trainer runs them (policy, MJX step, waypoints);
- ``rebuild``: alpha (KDE), dead-code resampling and the graph rebuild.

Each row also records each piece's lower + compile seconds (``<piece>_compile_s``): where the
trainer's compile time goes.

From these, per member: the time of one iteration = updates_per_iter agent updates (the
configured ``update_schedule``'s piece) + vq_updates_per_iter VQ updates + 1 rollout (training
and evaluation envs together) + rebuild / graph_every. (Before 2026-12-13 the rollout piece ran
the E training envs alone and the estimate counted 2 rollouts.)
Run it under different ``XLA_FLAGS`` (e.g. command buffers for while loops and conditionals)
in separate processes to compare them.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402


def _time(fn, args, repeats):
    """(median run seconds, lower + compile seconds) of ``jax.jit(fn)`` on ``args``."""
    import jax
    t = time.perf_counter()
    compiled = jax.jit(fn).lower(*args).compile()
    compile_s = time.perf_counter() - t
    jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t)
    times.sort()
    return times[len(times) // 2], compile_s


def build_pieces(tr, cfg, n, hp, n_steps):
    """The timed pieces of one iteration for ``n`` members of trainer ``tr``: ``(fns, args)``,
    each ``fns[name](*args)`` a pure function to jit (profile_trace.py uses them too)."""
    import jax
    import jax.numpy as jnp

    key = jax.random.key(0)
    state = jax.jit(tr.init)(key)

    def fill(m, hp_m):  # two random rollouts stored, so HER has episodes to draw from
        for i in range(2):
            k = jax.random.fold_in(m.key, i)
            s0 = tr._reset(k)
            ro, _ = tr._rollout(m, k, hp_m, s0, jnp.asarray(True), explore=True)
            m = tr._store(m, ro)
        return m

    members = jax.jit(jax.vmap(fill))(state.members, hp)
    jax.block_until_ready(members)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n))

    def agent_updates(mode):
        def f(ms, hps, ks):
            def one(m, h, k):
                first = None if mode == "select" else jnp.int32(0)
                a, met = tr.baseline.update_steps(
                    m.agent, m.buffer, k, h, n_steps, cfg.batch_size, first_step=first,
                    schedule="unrolled" if mode == "unrolled" else "cond")
                return a, met["critic_loss"]
            return jax.vmap(one)(ms, hps, ks)
        return f

    def vq_updates(ms, hps, ks):
        def one(m, h, k):
            def step(s, kk):
                batch, _ = tr._recent(m, kk, cfg.vq_batch_size)
                return tr.vq.update(s, batch, h["vq_lr"])
            return jax.lax.scan(step, m.vq, jax.random.split(k, n_steps))
        return jax.vmap(one)(ms, hps, ks)

    def rollout(ms, hps, ks):  # as Trainer.iteration: E training + E evaluation envs
        def one(m, h, k):
            e = cfg.num_envs
            s0 = tr._reset(k, 2 * e)
            explore = jnp.arange(2 * e) < e
            ro, _ = tr._rollout(m, k, h, s0, jnp.zeros((2 * e,), bool), explore=explore)
            return ro.obs
        return jax.vmap(one)(ms, hps, ks)

    def rebuild(ms, hps, ks):
        if tr.image:
            return jax.vmap(tr._rebuild_image)(ms, ks, hps).alpha
        return jax.vmap(tr._rebuild)(ms, ks, hps).alpha

    def loop(ms, hps, ks):
        x = jnp.zeros((n,), jnp.float32)
        return jax.lax.scan(lambda c, _: (c + 1.0, None), x, None, length=n_steps)[0]

    def loop_cond(ms, hps, ks):
        x = jnp.zeros((n,), jnp.float32)

        def step(c, i):
            c = jax.lax.cond(i % 2 == 0, lambda v: v * 1.0001 + 1.0, lambda v: v, c)
            return c, None
        return jax.lax.scan(step, x, jnp.arange(n_steps))[0]

    def scoped(f):  # traced under cfg.matmul_precision, as Trainer.train_chunk is
        def g(*args):
            with tr.precision():
                return f(*args)
        return g

    fns = {"loop": loop, "loop_cond": loop_cond, "agent_cond": agent_updates("cond"),
           "agent_select": agent_updates("select"),
           "agent_unrolled": agent_updates("unrolled"), "vq": vq_updates, "rollout": rollout,
           "rebuild": rebuild}
    return {name: scoped(f) for name, f in fns.items()}, (members, hp, keys)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="PointNMaze")
    ap.add_argument("--members", default="1,4,16")
    ap.add_argument("--steps", type=int, default=200, help="updates (or loop steps) per timing")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--pieces", default="loop,loop_cond,agent_cond,agent_select,agent_unrolled,vq,rollout,rebuild")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--label", default="", help="tag for the rows (e.g. the XLA_FLAGS variant)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    from benchmarks.trainer_speed import trainers_by_members
    from cqm_jax import config

    overrides = dict(kv.split("=", 1) for kv in args.set)
    base = config.from_dict(overrides, config.load_preset(args.preset))
    pieces = args.pieces.split(",")
    n_steps = args.steps
    rows = []
    for n, cfg, tr, hp in trainers_by_members(base, [int(s) for s in args.members.split(",")]):
        fns, fn_args = build_pieces(tr, cfg, n, hp, n_steps)
        row = dict(members=n, label=args.label, steps=n_steps)
        for p in pieces:
            dt, compile_s = _time(fns[p], fn_args, args.repeats)
            per = dt / n_steps if p.startswith(("loop", "agent", "vq")) else dt
            row[p + "_ms"] = 1e3 * per
            row[p + "_compile_s"] = compile_s
            print(f"members {n:3d} {p:13s} {1e3 * per:9.3f} ms"
                  + (" per step" if per is not dt else "     ")
                  + f"  (lower + compile {compile_s:.1f} s)", flush=True)
        s = tr.sizes
        agent_piece = "agent_" + cfg.update_schedule
        if all(k + "_ms" in row for k in (agent_piece, "vq", "rollout", "rebuild")):
            est = (s["updates_per_iter"] * row[agent_piece + "_ms"]
                   + s["vq_updates_per_iter"] * row["vq_ms"] + row["rollout_ms"]
                   + row["rebuild_ms"] / cfg.graph_every)
            row["iteration_estimate_ms"] = est
            row["env_steps_per_s_member_estimate"] = s["steps_per_iter"] / (est / 1e3)
            print(f"members {n:3d} iteration estimate {est:9.1f} ms -> "
                  f"{row['env_steps_per_s_member_estimate']:,.0f} env steps/s per member", flush=True)
        rows.append(row)
        save_results(args.out, rows, preset=args.preset, overrides=overrides, label=args.label,
                     xla_flags=os.environ.get("XLA_FLAGS", ""), complete=False)
    cols = [p + "_ms" for p in pieces]
    print("\n| members | " + " | ".join(cols) + " |\n|---:|" + "---:|" * len(cols))
    for r in rows:
        print(f"| {r['members']} | " + " | ".join(f"{r[c]:.3f}" for c in cols) + " |")
    save_results(args.out, rows, preset=args.preset, overrides=overrides, label=args.label,
                 xla_flags=os.environ.get("XLA_FLAGS", ""), sizes=dict(tr.sizes), complete=True)


if __name__ == "__main__":
    main()
