"""Eq. 6 for the -Viz envs: KL and alpha against coverage, on VQ latents of rendered images.

    python benchmarks/kde_calibration_viz.py --env PointNMaze-Viz \
        --out benchmarks/results/kde_calibration_pointn_viz_cpu.json
    python benchmarks/kde_calibration_viz.py --samples 200 --train-steps 2 --cells 7,3   # quick

The trainer's -Viz alpha (``Trainer._rebuild_image``) is ``1 / max(beta + kappa KL, 1)`` with the
KL of Gaussian KDEs on VQ latents: final-goal example states (``final_goal_samples(like=other
achieved states)``) rendered and encoded, against achieved images encoded. Session 35's first
GPU run read KL 56-91 and alpha 1 for every seed (beta -3, kappa 2e-3 keep alpha 1 below KL
2,000). Here, as ``benchmarks/kde_calibration.py`` for states, the achieved sets are synthetic
(``kde_calibration.make_rollouts``: small random actions started in the first c cells of the
route to the goal) and the KL is read for several c, so one sees what KL "covers the goal" and
"half the maze unexplored" give, and whether any beta / kappa separates them. Encoders:

- ``untrained``: a freshly initialised conv VQ-VAE encoder (the trainer's at its first rebuild);
- ``trained``: the same after ``--train-steps`` VQ-VAE updates (batch ``--batch``) on images of
  the full-coverage set (a VQ-VAE that has seen the whole maze, as late in a run).

Also the KL on the flattened images (``pixels``), and on the underlying 6-d states and x-y
(what the state envs use); ``kde_space`` offers latent, pixels and state to the trainer.
CPU is enough (a few thousand images; the training is the slow part).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.kde_calibration import achieved_sets, make_rollouts, route_cells  # noqa: E402
from benchmarks.results_io import save_results  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="PointNMaze-Viz")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--samples", type=int, default=2000, help="KDE samples each side (trainer: 2000)")
    ap.add_argument("--bandwidths", default="0.1,0.3,1.0")
    ap.add_argument("--beta", type=float, default=-3.0)
    ap.add_argument("--kappa", type=float, default=2e-3)
    ap.add_argument("--train-steps", type=int, default=300)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--upsample", default="subpixel", choices=("subpixel", "transpose"))
    ap.add_argument("--cells", default="", help="comma list of route cells covered (default: "
                    "all, all but one, 2/3 and 1/2 of the route)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    try:
        cover_counts = [int(c) for c in args.cells.split(",") if c.strip()]
    except ValueError:
        raise ValueError(f"--cells: a comma list of integers, got {args.cells!r}") from None
    for name in ("samples", "batch"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name}: must be positive, got {getattr(args, name)}")
    if args.train_steps < 0:
        raise ValueError(f"--train-steps: must be >= 0 (0: the untrained encoder only), "
                         f"got {args.train_steps}")
    try:
        bandwidths = [float(b) for b in args.bandwidths.split(",") if b.strip()]
    except ValueError:
        raise ValueError(f"--bandwidths: a comma list of numbers, got {args.bandwidths!r}") from None

    import jax
    import jax.numpy as jnp

    import envs_mjx
    from cqm_jax import curriculum as cur
    from cqm_jax.vqvae import make_vqvae

    env = envs_mjx.make(args.env, image_size=args.image_size)
    if not hasattr(env, "render_state"):
        raise ValueError(f"--env: must be an image env (-Viz), got {args.env!r}")
    inner = env.inner
    cells = jnp.asarray(route_cells(inner.spec))
    total = int(cells.shape[0])
    bad = [c for c in cover_counts if not 1 <= c <= total]
    if bad:
        raise ValueError(f"--cells: each count must lie in [1, {total}] (the route's cells), got {bad}")
    counts = sorted(set(cover_counts) or {total, total - 1, max(1, (2 * total) // 3),
                                          max(1, total // 2)}, reverse=True)
    n = args.samples
    t0 = time.perf_counter()
    rollouts = make_rollouts(inner, cells)
    render = jax.jit(lambda s: jax.lax.map(env.render_state, s, batch_size=256))
    sets = {}
    for c in counts:
        q, other = achieved_sets(rollouts, c, n, inner.observation_size)
        goal = inner.final_goal_samples(jax.random.PRNGKey(5), n, like=other)
        sets[c] = dict(q=q, goal=goal, q_img=render(q), goal_img=render(goal))
    print(f"sets of {counts} cells rendered ({time.perf_counter() - t0:.0f} s)", flush=True)

    vq = make_vqvae(env.observation_size, 128, 32, encoder="conv",
                    image_shape=tuple(env.observation_shape), upsample=args.upsample)
    state0 = vq.init(jax.random.PRNGKey(0))
    pool = sets[counts[0]]["q_img"]  # the widest coverage: a VQ-VAE that has seen the maze

    # one jitted step per Python iteration: on a 2-core CPU a lax.scan of conv updates ran far
    # slower than the same steps one call at a time (10 min for < 300 steps vs ~0.3 s a step)
    step = jax.jit(lambda st, k: vq.update(st, pool[jax.random.randint(k, (args.batch,), 0,
                                                                        pool.shape[0])], 3e-4))
    t = time.perf_counter()
    trained = jax.jit(vq.init_codebook_from_data)(state0, pool[:512], jax.random.PRNGKey(1))
    recon = []
    for k in jax.random.split(jax.random.PRNGKey(2), args.train_steps):
        trained, m = step(trained, k)
        recon.append(float(m["recon"]))
    recon = np.asarray(recon)
    train_s = time.perf_counter() - t
    print(f"VQ-VAE trained ({train_s:.0f} s)", flush=True)
    encoders = {"untrained": state0, "trained": trained}
    encode = jax.jit(lambda st, x: jax.lax.map(lambda b: vq.encode(st, b), x, batch_size=256))

    rows = []
    kl_fn = jax.jit(cur.kde_kl)  # one compile per input shape, bandwidth traced

    def add(c, space, bw, kl):
        rows.append(dict(cells_covered=c, of=total, space=space, bandwidth=bw, kl=kl,
                         alpha=float(cur.mixture_alpha(jnp.float32(kl), args.beta, args.kappa))))

    flat = lambda im: im.reshape(im.shape[0], -1).astype(jnp.float32)
    for c in counts:
        s = sets[c]
        spaces = {"state": (s["goal"], s["q"]), "xy": (s["goal"][:, :2], s["q"][:, :2]),
                  "pixels": (flat(s["goal_img"]), flat(s["q_img"]))}
        for name, st in encoders.items():
            spaces[f"latent_{name}"] = (encode(st, s["goal_img"]), encode(st, s["q_img"]))
        for space, (p, q) in spaces.items():
            for bw in bandwidths:
                add(c, space, bw, float(kl_fn(p, q, bw)))
        print(f"{c} cells: KLs done ({time.perf_counter() - t0:.0f} s)", flush=True)

    print(f"{args.env}: route of {total} cells; {n} samples a side; VQ-VAE ({args.upsample}) "
          f"trained {args.train_steps} steps in {train_s:.0f} s, recon {recon[:1].round(3).tolist()}"
          f" -> {recon[-10:].mean() if recon.size else float('nan'):.3f}; "
          f"alpha with beta {args.beta}, kappa {args.kappa}")
    lines = ["| space | bandwidth | " + " | ".join(f"{c}/{total} cells" for c in counts) + " |",
             "|---|---:|" + "---:|" * len(counts)]
    for space in dict.fromkeys(r["space"] for r in rows):
        for bw in bandwidths:
            cellsx = [next(r for r in rows if r["cells_covered"] == c and r["space"] == space
                           and r["bandwidth"] == bw) for c in counts]
            lines.append(f"| {space} | {bw} | " + " | ".join(
                f"KL {r['kl']:.1f}, a {r['alpha']:.2f}" for r in cellsx) + " |")
    print("\n".join(lines))
    save_results(args.out, rows, env=args.env, beta=args.beta, kappa=args.kappa,
                 train_steps=args.train_steps, train_s=train_s, upsample=args.upsample,
                 recon_first=float(recon[0]) if recon.size else None,
                 recon_last10=float(recon[-10:].mean()) if recon.size else None)
    if args.out:
        with open(os.path.splitext(args.out)[0] + ".md", "w") as f:
            f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
