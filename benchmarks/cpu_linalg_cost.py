"""What envs_mjx's CPU LAPACK mend (envs_mjx/_cpu_linalg.py) costs: random-action ant rollouts,
env steps per second, with the mend's XLA lowerings for every batch ("xla"), with jaxlib's LAPACK
for every batch ("lapack": the mend undone; batches that large can hang on a 2-core CPU), and as
shipped ("mended": LAPACK below the work limit). CPU only; one mode per process.

    python benchmarks/cpu_linalg_cost.py --mode lapack --batch 64 --steps 50
"""
from __future__ import annotations

import argparse
import json
import time


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mode", choices=["mended", "xla", "lapack"], default="mended")
    ap.add_argument("--env", default="AntUMaze")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=50)
    ap.add_argument("--out", default=None, help="append a JSON line here")
    args = ap.parse_args()
    if args.batch < 1 or args.steps < 1:
        raise ValueError(f"--batch/--steps: need positive counts, got {args.batch}, {args.steps}")

    import jax

    import envs_mjx
    from envs_mjx import _cpu_linalg
    if jax.default_backend() != "cpu":
        raise ValueError(f"backend: this measures the CPU mend, got {jax.default_backend()!r}")
    if args.mode != "mended" and not _cpu_linalg.register(args.mode):
        raise ValueError(f"--mode: {args.mode!r} needs jax's internal lowerings, not found here")

    env = envs_mjx.make(args.env)
    b, t = args.batch, args.steps
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), b))

    @jax.jit
    def roll(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (b, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.obs[:, 0]
        return jax.lax.scan(body, state, jax.random.split(key, t))

    t0 = time.perf_counter()
    state, _ = jax.block_until_ready(roll(state, jax.random.key(1)))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, xs = jax.block_until_ready(roll(state, jax.random.key(2)))
    run = time.perf_counter() - t0
    row = {"mode": args.mode, "env": args.env, "batch": b, "steps": t,
           "compile_and_first_s": round(first, 2), "run_s": round(run, 3),
           "env_steps_per_s": round(b * t / run, 1),
           "finite": bool(jax.numpy.isfinite(xs).all()), "jax": jax.__version__}
    print(json.dumps(row))
    if args.out:
        with open(args.out, "a") as fh:
            fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
