"""Render throughput: 64x64 images per second against batch size, for both -Viz cameras.

Techniques (``--techniques``):
  jax       envs_mjx.render: the exact JAX ray caster, full uint8 RGB image (what the envs use)
  mjx       mujoco.mjx.ray on the same MJCF (kinematics + one ray per pixel), depth and geom id
            only (no shading, so less work than ``jax``): the alternative we measured against
  env_step  VisionPointMazeEnv.step: point dynamics + one MJX physics step + the image

Usage:
  python benchmarks/render_throughput.py --quick --out benchmarks/results/render_cpu.json
  python benchmarks/render_throughput.py --out $OUT/render_throughput.json   # on a GPU
Writes the JSON to ``--out`` and a Markdown table beside it (same name, ``.md``).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import mjx  # noqa: E402

import envs_mjx  # noqa: E402

ENVS = ("PointNMaze-Viz", "PointSpiralMaze-Viz")
TECHNIQUES = ("jax", "mjx", "env_step")


def free_states(env, n: int, seed: int = 0) -> np.ndarray:
    """(n, 6) point states at random positions in free cells, random headings."""
    rng = np.random.default_rng(seed)
    cells = np.argwhere(env.spec.free)
    pick = cells[rng.integers(0, len(cells), n)]
    xy = np.array([env.spec.cell_center(i, j) for i, j in pick], np.float32)
    xy += rng.uniform(-1.5, 1.5, xy.shape).astype(np.float32)
    th = rng.uniform(-np.pi, np.pi, (n, 1)).astype(np.float32)
    return np.concatenate([xy, th, np.zeros((n, 3), np.float32)], -1)


def mjx_caster(env):
    """``qpos (3,) -> (depth (P,), geom (P,))`` with ``mjx.ray`` on the env's render model."""
    import mujoco

    from envs_mjx import render as render_lib
    # mjx.ray (3.17) indexes mat_rgba even for geoms without a material: give it one, unused.
    xml = env.render_xml.replace("<asset></asset>",
                                 '<asset><material name="unused" rgba="1 1 1 1"/></asset>')
    m = mjx.put_model(mujoco.MjModel.from_xml_string(xml))
    exclude = env.renderer.scene.agent_body if env.camera.mode == "ego" else -1

    def cast(qpos):
        d = mjx.kinematics(m, mjx.make_data(m).replace(qpos=qpos))
        o, v = render_lib.camera_rays(env.camera, qpos)
        return jax.vmap(lambda p, u: mjx.ray(m, d, p, u, bodyexclude=exclude))(o, v)
    return cast


def make_fn(env, technique: str):
    """A jitted batched function of (n, 6) states and its per-call input builder."""
    if technique == "jax":
        return jax.jit(jax.vmap(lambda s: env.renderer.render(s[:3]))), lambda s: s
    if technique == "mjx":
        cast = mjx_caster(env)
        return jax.jit(jax.vmap(lambda s: cast(s[:3]))), lambda s: s
    if technique == "env_step":
        def build(states):
            keys = jax.random.split(jax.random.PRNGKey(0), states.shape[0])
            st = jax.jit(jax.vmap(env.reset))(keys)
            inner = st.inner.replace(obs=states, qpos=states[:, :3], qvel=states[:, 3:])
            act = jnp.zeros((states.shape[0], env.action_size), jnp.float32) + 0.3
            return st.replace(inner=inner), act
        step = jax.jit(jax.vmap(env.step))
        return (lambda args: step(*args)), build
    raise ValueError(f"--techniques: unknown technique {technique!r}; known: {TECHNIQUES}")


def time_one(fn, args, min_time: float, max_reps: int):
    """(compile_s, seconds per call) with block_until_ready, repeating for >= min_time."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn(args))
    compile_s = time.perf_counter() - t0
    reps, t0 = 0, time.perf_counter()
    while True:
        jax.block_until_ready(fn(args))
        reps += 1
        el = time.perf_counter() - t0
        if el >= min_time or reps >= max_reps:
            return compile_s, el / reps


def run(args, save) -> dict:
    """Time every (technique, env, batch); ``save(result)`` after each point, so a run cut
    short still leaves what it measured."""
    dev = jax.devices()[0]
    res = dict(card=getattr(dev, "device_kind", str(dev)), platform=dev.platform,
               command=" ".join(["python"] + sys.argv),
               date=datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               jax=jax.__version__, python=platform.python_version(), rows=[])
    envs = {name: envs_mjx.make(name) for name in args.envs}
    for tech in args.techniques:  # the renderer first: it is what a short run must not miss
        batches = {"jax": args.batches, "env_step": args.step_batches,
                   "mjx": [b for b in args.batches if b <= args.mjx_max_batch]}[tech]
        for name, env in envs.items():
            fn, build = make_fn(env, tech)
            for b in batches:
                inp = build(jnp.asarray(free_states(env, b)))
                compile_s, per_call = time_one(fn, inp, args.min_time, args.max_reps)
                res["rows"].append(dict(env=name, camera=env.camera.mode, technique=tech,
                                        batch=b, seconds_per_call=per_call,
                                        images_per_s=b / per_call, compile_s=compile_s))
                print(f"{name:20s} {tech:8s} batch {b:6d}  {b / per_call:12.0f} img/s  "
                      f"{per_call * 1e3:9.3f} ms/call  (compile {compile_s:.1f}s)", flush=True)
                save(res)
    return res


def to_markdown(res: dict) -> str:
    lines = [f"# Render throughput on {res['card']} ({res['platform']})", "",
             f"Command: `{res['command']}`  ", f"Date: {res['date']}, jax {res['jax']}", "",
             "Images per second (64x64x3); `mjx` is depth + geom id only, `env_step` includes "
             "the point dynamics and one MJX physics step.", ""]
    keys = sorted({(r["env"], r["technique"]) for r in res["rows"]})
    batches = sorted({r["batch"] for r in res["rows"]})
    lines.append("| env | technique | " + " | ".join(f"B={b}" for b in batches) + " |")
    lines.append("|---|---|" + "---|" * len(batches))
    for env, tech in keys:
        cell = {r["batch"]: r["images_per_s"] for r in res["rows"]
                if r["env"] == env and r["technique"] == tech}
        lines.append(f"| {env} | {tech} | " + " | ".join(
            f"{cell[b]:,.0f}" if b in cell else "-" for b in batches) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="JSON path; the .md table goes beside it")
    p.add_argument("--quick", action="store_true", help="small batches for the CPU")
    p.add_argument("--batches", type=int, nargs="+", default=None)
    p.add_argument("--envs", nargs="+", default=list(ENVS), choices=ENVS)
    p.add_argument("--techniques", nargs="+", default=list(TECHNIQUES), choices=TECHNIQUES)
    p.add_argument("--step-batches", type=int, nargs="+", default=None,
                   help="batches for env_step (each one compiles the MJX physics step)")
    p.add_argument("--mjx-max-batch", type=int, default=1024,
                   help="largest batch for the (slow) mjx technique")
    p.add_argument("--min-time", type=float, default=0.5, help="seconds timed per point")
    p.add_argument("--max-reps", type=int, default=200)
    args = p.parse_args(argv)
    if args.batches is None:
        args.batches = [1, 4, 16, 64] if args.quick else [1, 16, 256, 1024, 4096, 16384]
    if args.step_batches is None:
        args.step_batches = [16] if args.quick else [4096]
    for flag, vals in (("--batches", args.batches), ("--step-batches", args.step_batches)):
        if any(b < 1 for b in vals):
            raise ValueError(f"{flag}: must be positive, got {vals}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)

    def save(res):
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
        with open(os.path.splitext(args.out)[0] + ".md", "w") as f:
            f.write(to_markdown(res))

    print(to_markdown(run(args, save)))


if __name__ == "__main__":
    main()
