"""Point-maze env steps per second against batch size, JAX/MJX vs MuJoCo's C stepping.

    python benchmarks/env_throughput.py --out benchmarks/results/env_throughput_cpu.json
    python benchmarks/env_throughput.py --max-log2 20 --cpu-procs 16 --out $OUT/env.json   # GPU

For each point maze and batch size (powers of two up to 2**max_log2) it times a jitted
``lax.scan`` of vmapped random-action steps (random actions drawn inside the scan), with the
full env (kinematic move + one MJX RK4 step + wall rule) and with the kinematic rule alone
(``physics=False``: the wall rule's cost without MJX), compile excluded. Beside it, MuJoCo's C
``mj_step`` of the same XML plus the same rule in NumPy, in ``--cpu-procs`` processes, which is
what a user would run instead. Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402

ENVS = ["PointNMaze", "PointSpiralMaze", "Point3WayMaze"]


def time_jax(name: str, batch: int, steps: int, physics: bool, reps: int = 3) -> float:
    import jax
    import jax.numpy as jnp

    import envs_mjx
    env = envs_mjx.make(name, physics=physics)
    low, high = jnp.asarray(env.action_low), jnp.asarray(env.action_high)

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        states = jax.vmap(env.reset)(jax.random.split(k0, batch))

        def body(s, k):
            a = jax.random.uniform(k, (batch, 2), minval=low, maxval=high)
            return jax.vmap(env.step)(s, a), None

        s, _ = jax.lax.scan(body, states, jax.random.split(k1, steps))
        return s.obs.sum()

    run(jax.random.key(0)).block_until_ready()
    best = np.inf
    for r in range(reps):
        t = time.perf_counter()
        run(jax.random.key(r + 1)).block_until_ready()
        best = min(best, time.perf_counter() - t)
    return batch * steps / best


def _c_worker(args):
    name, n_steps, seed = args
    os.environ["JAX_PLATFORMS"] = "cpu"  # the workers must not each grab the GPU's memory
    import mujoco

    import envs_mjx
    env = envs_mjx.make(name)
    m = mujoco.MjModel.from_xml_string(env.xml)
    m.opt.iterations, m.opt.ls_iterations = 4, 8
    d = mujoco.MjData(m)
    segs = env.segments.astype(np.float64)
    rng = np.random.default_rng(seed)
    acts = rng.uniform(env.action_low, env.action_high, (n_steps, 2))
    t = time.perf_counter()
    for a in acts:
        old = d.qpos[:2].copy()
        th = (d.qpos[2] + a[1] + np.pi) % (2 * np.pi) - np.pi
        d.qpos[:] = (old[0] + np.cos(th) * a[0], old[1] + np.sin(th) * a[0], th)
        np.clip(d.qvel, -10, 10, out=d.qvel)
        mujoco.mj_step(m, d)
        d.qpos[:2] = _np_wall_rule(old, d.qpos[:2].copy(), segs)
    return n_steps / (time.perf_counter() - t)


def _np_crossings(p0, p1, segs):
    """(hit, t) of the move p0 -> p1 against every segment, in vectorised NumPy."""
    d = p1 - p0
    e = segs[:, 2:] - segs[:, :2]
    q = segs[:, :2] - p0
    den = d[0] * e[:, 1] - d[1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[:, 0] * e[:, 1] - q[:, 1] * e[:, 0]) / den
        s = (q[:, 0] * d[1] - q[:, 1] * d[0]) / den
    return (den != 0) & (t >= 0) & (t <= 1) & (s >= 0) & (s <= 1), t


def _np_wall_rule(p0, p1, segs):
    """The wall rule in NumPy (the C baseline's rule)."""
    hit, t = _np_crossings(p0, p1, segs)
    if not hit.any():
        return p1
    k = np.argmin(np.where(hit, t, np.inf))
    c = p0 + t[k] * (p1 - p0)
    a, b = segs[k, :2], segs[k, 2:]
    u = (b - a) / np.linalg.norm(b - a)
    refl = a + 2 * np.dot(p1 - a, u) * u - (p1 - a)
    land = c + 0.8 * (refl - c)
    return p0 if _np_crossings(p0, land, segs)[0].any() else land


def time_c(name: str, procs: int, n_steps: int) -> float:
    with mp.get_context("spawn").Pool(procs) as pool:
        rates = pool.map(_c_worker, [(name, n_steps, i) for i in range(procs)])
    return float(sum(rates))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--max-log2", type=int, default=12, help="largest batch is 2**max_log2")
    ap.add_argument("--physics-max-log2", type=int, default=18,
                    help="largest batch for the MJX rows (memory: one mjx.Data per env)")
    ap.add_argument("--min-log2", type=int, default=0)
    ap.add_argument("--log2-stride", type=int, default=2)
    ap.add_argument("--steps", type=int, default=100, help="env steps per timed scan")
    ap.add_argument("--envs", default=",".join(ENVS))
    ap.add_argument("--cpu-procs", type=int, default=os.cpu_count())
    ap.add_argument("--c-steps", type=int, default=20000, help="C steps per process")
    ap.add_argument("--no-kinematic", action="store_true", help="skip the physics=False rows")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    rows = []
    for name in args.envs.split(","):
        c_rate = time_c(name, args.cpu_procs, args.c_steps)
        rows.append(dict(env=name, impl=f"mujoco C, {args.cpu_procs} procs", batch=args.cpu_procs,
                         steps_per_s=c_rate))
        print(f"{name:16s} mujoco-C x{args.cpu_procs:<3d} {c_rate:14,.0f} steps/s", flush=True)
        for lg in range(args.min_log2, args.max_log2 + 1, args.log2_stride):
            batch = 2 ** lg
            steps = max(10, min(args.steps, 2 ** 22 // batch)) if batch > 1 else args.steps
            for physics in ([True] if args.no_kinematic else [True, False]):
                if physics and lg > args.physics_max_log2:
                    continue
                rate = time_jax(name, batch, steps, physics)
                impl = "jax+mjx" if physics else "jax kinematic only"
                rows.append(dict(env=name, impl=impl, batch=batch, steps_per_s=rate))
                print(f"{name:16s} {impl:20s} batch {batch:8d} {rate:14,.0f} steps/s", flush=True)
                save_results(args.out, rows, complete=False)  # a cut run keeps its rows
    print("\n| env | impl | batch | env steps/s |\n|---|---|---:|---:|")
    for r in rows:
        print(f"| {r['env']} | {r['impl']} | {r['batch']} | {r['steps_per_s']:,.0f} |")
    save_results(args.out, rows, complete=True)

if __name__ == "__main__":
    main()
