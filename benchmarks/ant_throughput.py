"""Ant-maze env steps per second: MJX on the accelerator against MuJoCo C on every CPU core.

    python benchmarks/ant_throughput.py --env AntUMaze --batch-sizes 4096,16384,65536 \
        --steps 100 --variants default,pyramidal,cg --out benchmarks/results/ant_throughput.json

Accelerator: ``jax.jit`` of a ``lax.scan`` over ``--steps`` env steps of ``jax.vmap(env.step)``
with uniform random actions drawn on the device; the batch starts scattered over the maze's free
cells (so that some ants touch walls). Compile time is reported apart; the rate is the best of
``--repeats`` timed runs. ``--variants`` time other physics settings at ``--variant-batch``
(named below), including ``full_data``: the same physics carrying the whole ``mjx.Data`` between
env steps instead of the env's ``qpos, qvel, qacc_warmstart``.

CPU: one process per core (``--cpu-procs``, default all), each stepping MuJoCo C
(``mujoco.mj_step(m, d, nstep=frame_skip)``, random actions, the 29-d observation read after each
env step, reset at the horizon) on the env's brute-force XML (every wall cell collides; MuJoCo's
own broad phase culls them) with the same solver options, for ``--cpu-seconds``.

Prints a table and writes JSON to ``--out`` (and the table as Markdown next to it).
"""

from __future__ import annotations

import argparse
import datetime
import json
import multiprocessing as mp
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

VARIANTS = {  # name -> AntMazeEnv keyword overrides (on top of the env's defaults)
    "default": {},
    "pyramidal": {"cone": "pyramidal"},
    "cg": {"solver": "cg"},
    "newton_it2_ls4": {"iterations": 2, "ls_iterations": 4},
    "newton_it4_ls8": {"iterations": 4, "ls_iterations": 8},
    "newton_it4_ls2": {"iterations": 4, "ls_iterations": 2},
    "newton_it3": {"iterations": 3},
    "cg_it8": {"solver": "cg", "iterations": 8},
    "contacts_8_ls2": {"max_contact_points": 8, "ls_iterations": 2},
    "contacts_8": {"max_contact_points": 8},
    "contacts_12": {"max_contact_points": 12},  # the default to session 33 (8 since 34)
    "contacts_24": {"max_contact_points": 24},
    "contacts_uncapped": {"max_contact_points": None},
    "rk4": {"integrator": "rk4"},
    "full_data": {},  # carries mjx.Data (see module doc)
}


def _cpu_worker(args):
    """One process: MuJoCo C env steps for ``seconds``; returns (env steps, elapsed)."""
    xml, qpos0, frame_skip, horizon, seconds, seed = args
    import mujoco  # noqa: PLC0415 (spawned process: keep its imports small)
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (1024, m.nu))

    def reset():
        d.qpos[:] = qpos0 + rng.uniform(-0.1, 0.1, m.nq)
        d.qvel[:] = 0.1 * rng.normal(size=m.nv)
        d.qacc_warmstart[:] = 0

    reset()
    n, t, start = 0, 0, time.perf_counter()
    while True:
        d.ctrl[:] = actions[n % 1024]
        mujoco.mj_step(m, d, nstep=frame_skip)
        obs = np.concatenate([d.qpos[:15], d.qvel[:14]])  # what an env hands back
        n += 1
        t += 1
        if t >= horizon or not np.all(np.isfinite(obs)):
            reset()
            t = 0
        if n % 64 == 0 and time.perf_counter() - start > seconds:
            return n, time.perf_counter() - start


def cpu_baseline(env, procs: int, seconds: float) -> dict:
    """Env steps/s of MuJoCo C over ``procs`` processes running at once."""
    xml = env.reference_xml(full_walls=True)
    jobs = [(xml, env.qpos0.astype(np.float64), env.frame_skip, env.horizon, seconds, k)
            for k in range(procs)]
    with mp.get_context("spawn").Pool(procs) as pool:
        out = pool.map(_cpu_worker, jobs)
    per_proc = [n / dt for n, dt in out]
    return {"procs": procs, "seconds": seconds, "steps_per_s": float(sum(per_proc)),
            "per_process_steps_per_s": float(np.mean(per_proc))}


def _scatter(env, state, key):
    """Move each env's ant to a random point of a random free cell (within 1.3 of its centre)."""
    import jax
    import jax.numpy as jnp
    free = np.argwhere(env.spec.free)
    centres = jnp.asarray([env.spec.cell_center(i, j) for i, j in free], jnp.float32)
    k1, k2 = jax.random.split(key)
    b = state.qpos.shape[0]
    idx = jax.random.randint(k1, (b,), 0, len(free))
    xy = centres[idx] + jax.random.uniform(k2, (b, 2), minval=-1.3, maxval=1.3)
    return state.replace(qpos=state.qpos.at[:, :2].set(xy))


def make_rollout(env, batch: int, steps: int, full_data: bool = False):
    """``key -> final x-y`` of ``steps`` batched env steps (see the module doc), to be jitted."""
    import jax
    import jax.numpy as jnp
    from mujoco import mjx

    def rollout(key):
        k0, k1, k2 = jax.random.split(key, 3)
        state = _scatter(env, jax.vmap(env.reset)(jax.random.split(k0, batch)), k1)
        if not full_data:
            def body(s, k):
                a = jax.random.uniform(k, (batch, 8), minval=-1.0, maxval=1.0)
                return jax.vmap(env.step)(s, a), None
            state, _ = jax.lax.scan(body, state, jax.random.split(k2, steps))
            return state.obs[:, :2]

        def one(d, a):
            def sub(d, _):
                d = d.replace(mocap_pos=env.local_walls(d.qpos[:2]))
                return mjx.step(env.mjx_model, d), None
            d, _ = jax.lax.scan(sub, d.replace(ctrl=a), None, length=env.frame_skip)
            return d

        data = jax.vmap(lambda q, v: env._data0.replace(qpos=q, qvel=v))(state.qpos, state.qvel)

        def body(d, k):
            a = jax.random.uniform(k, (batch, 8), minval=-1.0, maxval=1.0)
            d = jax.vmap(one)(d, a)
            obs = jnp.concatenate([d.qpos[:, :15], d.qvel[:, :14]], axis=1)
            return d, obs[:, 0]
        data, _ = jax.lax.scan(body, data, jax.random.split(k2, steps))
        return data.qpos[:, :2]

    return rollout


def fidelity(env, batch: int = 8, steps: int = 30, seed: int = 0) -> dict:
    """Worst one-env-step gap between this env (MJX) and MuJoCo C run to convergence (100 / 50
    solver iterations) on the same XML, each step starting from the MJX state; the ants start
    scattered and get kicked (3 m/s, random direction) every 4 steps, so walls get hit."""
    import jax
    import jax.numpy as jnp
    import mujoco
    m = mujoco.MjModel.from_xml_string(env.xml)
    m.opt.iterations, m.opt.ls_iterations = 100, 50
    walls = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"local_wall_{k}") for k in range(3)}
    step, local_walls = jax.jit(jax.vmap(env.step)), jax.jit(env.local_walls)
    key = jax.random.PRNGKey(seed)
    state = _scatter(env, jax.vmap(env.reset)(jax.random.split(key, batch)), key)
    rng = np.random.default_rng(seed)
    datas = [mujoco.MjData(m) for _ in range(batch)]
    dq = dv = 0.0
    wall_steps = 0
    for t in range(steps):
        if t % 4 == 0:
            ang = rng.uniform(0, 2 * np.pi, batch)
            kick = 3.0 * np.stack([np.cos(ang), np.sin(ang)], 1)
            state = state.replace(qvel=state.qvel.at[:, :2].set(jnp.asarray(kick, jnp.float32)))
        action = rng.uniform(-1, 1, (batch, 8)).astype(np.float32)
        for b, d in enumerate(datas):
            d.qpos[:], d.qvel[:] = np.asarray(state.qpos[b]), np.asarray(state.qvel[b])
            d.qacc_warmstart[:], d.ctrl[:] = np.asarray(state.qacc_warmstart[b]), action[b]
            for _ in range(env.frame_skip):
                d.mocap_pos[:] = np.asarray(local_walls(jnp.asarray(d.qpos[:2], jnp.float32)))
                mujoco.mj_step(m, d)
                wall_steps += any({c.geom1, c.geom2} & walls for c in d.contact[:d.ncon])
        state = step(state, jnp.asarray(action))
        dq = max(dq, float(np.abs(np.asarray(state.qpos) - [d.qpos for d in datas]).max()))
        dv = max(dv, float(np.abs(np.asarray(state.qvel) - [d.qvel for d in datas]).max()))
    return {"max_dqpos": dq, "max_dqvel": dv, "wall_contact_physics_steps": wall_steps,
            "physics_steps": batch * steps * env.frame_skip}


def state_bytes(env, full_data: bool) -> int:
    """Bytes of the per-env state carried between env steps."""
    import jax
    tree = env._data0 if full_data else env.reset(jax.random.PRNGKey(0))
    return int(sum(np.asarray(x).nbytes for x in jax.tree_util.tree_leaves(tree)))


def time_rollout(env, batch, steps, repeats, full_data=False):
    """``(row, compiled rollout)``: the row has the compile time, the best of ``repeats`` timed
    runs and the temp memory; the compiled rollout is returned for ``profile`` to reuse."""
    import jax
    t0 = time.perf_counter()
    f = jax.jit(make_rollout(env, batch, steps, full_data)).lower(jax.random.PRNGKey(0)).compile()
    compile_s = time.perf_counter() - t0
    mem = f.memory_analysis()
    temp_mb = round(getattr(mem, "temp_size_in_bytes", 0) / 2**20, 1) if mem is not None else None
    jax.block_until_ready(f(jax.random.PRNGKey(0)))
    best = np.inf
    for r in range(repeats):
        t0 = time.perf_counter()
        xy = jax.block_until_ready(f(jax.random.PRNGKey(r + 1)))
        best = min(best, time.perf_counter() - t0)
    return {"batch": batch, "steps": steps, "compile_s": round(compile_s, 2),
            "run_s": round(best, 4), "steps_per_s": float(batch * steps / best),
            "temp_mb": temp_mb,
            "finite": bool(np.all(np.isfinite(np.asarray(xy))))}, f


def profile(env, batch: int, steps: int, top: int, trace_dir: str, compiled=None) -> dict:
    """Where the device time of ``steps`` batched env steps goes: one traced call of the
    compiled rollout (``compiled``, e.g. ``time_rollout``'s at this batch, or compiled here),
    summarised by ``benchmarks/profile_trace.py`` (kernels by name and kind, and by source line
    inside MJX)."""
    import jax
    from benchmarks.profile_trace import hlo_index, summarise, traced_events

    key = jax.random.PRNGKey(0)
    f = compiled or jax.jit(make_rollout(env, batch, steps)).lower(key).compile()
    jax.block_until_ready(f(key))  # warm (a compiled rollout's first run)
    events, source, wall, _ = traced_events(lambda: f(key), 1, trace_dir)
    summary = summarise(events, top, hlo_index(f.as_text(), prefer="mjx/_src"))
    return {"batch": batch, "steps": steps, "source": source, "wall_ms": 1e3 * wall, **summary}


def _table(rows, cols) -> str:
    head = "| " + " | ".join(cols) + " |\n|" + "|".join("---:" for _ in cols) + "|\n"
    def fmt(v):
        if isinstance(v, float):
            return f"{v:,.0f}" if v > 100 else f"{v:.3g}"
        return str(v)
    return head + "".join("| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |\n" for r in rows)


def markdown(res: dict) -> str:
    """The results of :func:`main` (its JSON) as Markdown tables."""
    md = f"# Ant-maze throughput: {res['device']} ({res['date']})\n\n`{res['command']}`\n\n"
    md += f"env {res['env']}, options {res['env_options']}\n\n"
    if res["cpu"]:
        md += (f"MuJoCo C on {res['cpu']['procs']} processes ({res['host_cpus']} CPUs): "
               f"{res['cpu']['steps_per_s']:,.0f} env steps/s\n\n")
    if res["batch"]:
        md += _table(res["batch"], ["batch", "steps_per_s", "x_cpu", "compile_s", "run_s",
                                    "temp_mb"]) + "\n"
    if res["variants"]:
        md += _table(res["variants"], ["variant", "options", "batch", "steps_per_s", "compile_s",
                                       "temp_mb", "max_dqpos", "max_dqvel",
                                       "wall_contact_physics_steps"]) + "\n"
    md += f"state bytes per env: {res['state_bytes_per_env']}\n"
    prof = res.get("profile")
    if prof:
        md += (f"\nProfile, batch {prof['batch']}, {prof['steps']} env steps: summed device time "
               f"{prof['total_ms']:.1f} ms (wall {prof['wall_ms']:.1f} ms traced)\n\n")
        md += _table([dict(kind=k, ms=v["total_ms"], share=f"{v['share']:.1%}")
                      for k, v in prof["kinds"].items()], ["kind", "ms", "share"]) + "\n"
        md += _table([dict(source=r["source"][:120], ms=r["total_ms"], share=f"{r['share']:.1%}")
                      for r in prof["by_source"]], ["source", "ms", "share"]) + "\n"
        md += _table([dict(name=r["name"][:60], count=r["count"], ms=r["total_ms"],
                           share=f"{r['share']:.1%}",
                           op=(r.get("hlo") or {}).get("op_name", "").rsplit("/", 1)[-1][:40])
                      for r in prof["top"]], ["name", "count", "ms", "share", "op"])
    return md


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="AntUMaze", choices=["AntUMaze", "Ant2WayMaze"])
    p.add_argument("--batch-sizes", default="1024,4096,16384,65536")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--variants", default="", help=f"comma list of {sorted(VARIANTS)}")
    p.add_argument("--variant-batch", type=int, default=16384, help="0: no speed timing")
    p.add_argument("--fidelity", action="store_true",
                   help="also measure each variant against converged MuJoCo C (CPU is fine)")
    p.add_argument("--cpu-procs", type=int, default=0, help="0: os.cpu_count(); -1: skip")
    p.add_argument("--cpu-seconds", type=float, default=10.0)
    p.add_argument("--budget-s", type=float, default=1e9, help="start nothing new after this")
    p.add_argument("--profile", type=int, default=0, metavar="BATCH",
                   help="also profile --steps env steps of the default at this batch (0: no)")
    p.add_argument("--profile-top", type=int, default=20)
    p.add_argument("--trace-dir", default="/tmp/cqm_ant_profile")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    for v in filter(None, args.variants.split(",")):
        if v not in VARIANTS:
            raise ValueError(f"--variants: unknown variant {v!r}; known: {sorted(VARIANTS)}")
    start = time.perf_counter()
    import jax
    import envs_mjx
    dev = jax.devices()[0]
    res = {"command": " ".join([os.path.basename(sys.executable)] + sys.argv),
           "date": datetime.datetime.now().isoformat(timespec="seconds"),
           "device": getattr(dev, "device_kind", str(dev)), "platform": dev.platform,
           "host_cpus": os.cpu_count(), "cpu_model": platform.processor() or platform.machine(),
           "jax": jax.__version__, "env": args.env, "batch": [], "variants": [], "cpu": None}
    env = envs_mjx.make(args.env)
    res["env_options"] = env.physics_options
    res["state_bytes_per_env"] = {"compact": state_bytes(env, False),
                                  "full_mjx_data": state_bytes(env, True)}

    def save():
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)

    if args.cpu_procs >= 0:
        procs = args.cpu_procs or os.cpu_count()
        res["cpu"] = cpu_baseline(env, procs, args.cpu_seconds)
        print(f"MuJoCo C, {procs} processes: {res['cpu']['steps_per_s']:,.0f} env steps/s")
        save()
    profiled = None
    for b in [int(x) for x in args.batch_sizes.split(",") if x]:
        if time.perf_counter() - start > args.budget_s:
            break
        r, f = time_rollout(env, b, args.steps, args.repeats)
        if b == args.profile:
            profiled = f  # the profile below reuses this compile
        if res["cpu"]:
            r["x_cpu"] = round(r["steps_per_s"] / res["cpu"]["steps_per_s"], 1)
        res["batch"].append(r)
        print(r, flush=True)
        save()
    for name in filter(None, args.variants.split(",")):
        if time.perf_counter() - start > args.budget_s:
            break
        venv = envs_mjx.make(args.env, **VARIANTS[name])
        r = {"variant": name, "options": VARIANTS[name]}
        if args.variant_batch > 0:
            r.update(time_rollout(venv, args.variant_batch, args.steps, args.repeats,
                                  full_data=name == "full_data")[0])
        if args.fidelity and name != "full_data":  # full_data: the default's physics
            r.update(fidelity(venv))
        res["variants"].append(r)
        print(r, flush=True)
        save()
    if args.profile > 0 and time.perf_counter() - start <= args.budget_s:
        res["profile"] = profile(env, args.profile, args.steps, args.profile_top, args.trace_dir,
                                 profiled)
        save()
    save()
    md = markdown(res)
    print(md)
    with open(os.path.splitext(args.out)[0] + ".md", "w") as f:
        f.write(md)


if __name__ == "__main__":
    main()
