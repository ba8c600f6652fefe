"""Do the image VQ-VAE's codes tell places apart? Code purity in x-y on rendered -Viz images.

    python benchmarks/vq_position_probe.py --env PointSpiralMaze-Viz \
        --out benchmarks/results/vq_position_probe_spiral_viz_cpu.json
    python benchmarks/vq_position_probe.py --updates 20 --eval-every 10 --samples 512   # quick
    python benchmarks/vq_position_probe.py --updates 750 --near-share 0.8 --near-cells 3  # skewed

CQM's image curriculum rests on the codes: a landmark is a stored observation of a code, Eq. 5's
uncertainty counts visits per code, and the graph's nodes are the codes' landmarks. If images
of far-apart places share a code, the landmarks of a code are a random draw of where the data
was, not of one place. Here the preset's conv VQ-VAE (``trainer.make_vq``: its codes, latent,
decoder, conv dtype) trains on images of a coverage set spread over the whole maze (the best
case: ``kde_calibration.make_rollouts``' small random actions started in every route cell),
with the preset's learning rate, batch, data-dependent codebook start and dead-code resampling
every ``vq_resample_every`` updates, and every ``--eval-every`` updates a held-out draw of the
same episodes is quantised and read:

- ``codes_used``: distinct codes among the held-out images;
- ``xy_r2``: the share of the images' x-y variance between codes (1: each code one place;
  ``chance``: the same with the codes permuted, what a code that ignores the image gives);
- ``within_code_xy``: the images' mean x-y distance to their code's mean x-y;
- ``recon_vs_mean_image``: the VQ-VAE's pixel MSE over that of the held-out mean image (1:
  it draws the average image, the maze without the point; below 1 it draws the point);
- ``voronoi_r2``: a reference, ``xy_r2`` of a code that is the nearest of ``num_codes`` x-y
  centres drawn from the training set (what a position-pure codebook of that size reaches).

``--near-share P --near-cells C`` trains on skewed data instead, as a run's recent buffer is:
a share P of the images from episodes started in the first C route cells (breadth-first from
the start), the rest from the others; the held-out draw is skewed alike, and a second one
spreads over the far cells only. Then every read also builds the trainer's landmarks (a
stored observation per code, ``trainer.pick_per_code``: a uniform draw among 2048 candidates
of the training pool quantised to the code) and, for comparison, the candidate nearest its
code's vector, and reads them from the far images' side:

- ``far_codes`` / ``far_codes_shared``: distinct codes of the far images, and how many of them
  near images use too;
- ``far_xy_r2``: ``xy_r2`` over the far images alone;
- ``far_to_landmark_random`` / ``far_to_landmark_nearest``: median x-y distance from a far
  image to its code's landmark; ``far_landmark_near_random`` / ``..._nearest``: the share of
  far images whose code's landmark lies in the near cells; ``far_no_landmark``: the share
  whose code has no candidate;
- ``landmarks_far_random`` / ``..._nearest``: how many of the codes' landmarks lie in the
  far cells.

CPU is enough (one jitted update per Python call: on a 2-core CPU a ``lax.scan`` of conv
updates ran far slower, ``kde_calibration_viz.py``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.kde_calibration import (achieved_pool, achieved_sets, draw_sets,  # noqa: E402
                                        make_rollouts, route_cells)
from benchmarks.results_io import save_results  # noqa: E402


def xy_r2(xy: np.ndarray, codes: np.ndarray) -> tuple[float, float]:
    """(share of the x-y variance between codes, mean distance to the code's mean x-y)."""
    xy, codes = np.asarray(xy, float), np.asarray(codes)
    total = np.sum((xy - xy.mean(0)) ** 2)
    centre = np.zeros_like(xy)
    for c in np.unique(codes):
        sel = codes == c
        centre[sel] = xy[sel].mean(0)
    within = np.sum((xy - centre) ** 2)
    return float(1.0 - within / total), float(np.mean(np.linalg.norm(xy - centre, axis=1)))


def far_landmark_reads(cand_codes, cand_d2, cand_xy, cand_near, random_pick, far_codes, far_xy,
                       near_codes) -> dict:
    """The skewed mode's landmark reads (module doc) from plain arrays: the candidates' codes,
    squared distances to their code's vector, x-y and near flags; ``random_pick`` (K,) the
    trainer's candidate per code (-1: none); the far images' codes and x-y; the near held-out
    images' codes. The nearest landmark of a code is its candidate of least ``cand_d2``."""
    nearest_pick = np.full(random_pick.shape[0], -1)
    for code in np.unique(cand_codes):
        sel = np.flatnonzero(cand_codes == code)
        nearest_pick[code] = sel[np.argmin(cand_d2[sel])]
    out = dict(far_codes=int(len(np.unique(far_codes))),
               far_codes_shared=int(len(np.intersect1d(far_codes, near_codes))),
               far_xy_r2=xy_r2(far_xy, far_codes)[0],
               far_no_landmark=float(np.mean(random_pick[far_codes] < 0)))
    for name, lm in (("random", random_pick), ("nearest", nearest_pick)):
        idx = lm[far_codes]
        has = idx >= 0
        at = cand_xy[np.maximum(idx, 0)]
        out[f"far_to_landmark_{name}"] = float(np.median(
            np.linalg.norm(far_xy[has] - at[has], axis=1))) if has.any() else float("nan")
        out[f"far_landmark_near_{name}"] = (float(np.mean(cand_near[idx[has]])) if has.any()
                                            else float("nan"))
        out[f"landmarks_far_{name}"] = int(np.sum(~cand_near[lm[lm >= 0]]))
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="PointSpiralMaze-Viz",
                    choices=("PointSpiralMaze-Viz", "PointNMaze-Viz"))
    ap.add_argument("--preset", default=None, help="config preset for the VQ-VAE and its "
                    "training (default: the env's own preset)")
    ap.add_argument("--samples", type=int, default=4096, help="training and held-out images each")
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--eval-every", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--near-share", type=float, default=None,
                    help="skewed data: this share of the images near the start (default: even)")
    ap.add_argument("--near-cells", type=int, default=3,
                    help="with --near-share: the first this many route cells are 'near'")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    for name in ("samples", "updates", "eval_every"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name.replace('_', '-')}: must be positive, got {getattr(args, name)}")
    if args.near_share is not None and not 0.0 < args.near_share < 1.0:
        raise ValueError(f"--near-share: must lie strictly between 0 and 1, got {args.near_share}")

    import jax
    import jax.numpy as jnp

    import envs_mjx
    from cqm_jax import config as config_lib
    from cqm_jax.trainer import make_vq, pick_per_code

    cfg = config_lib.load_preset(args.preset or args.env)
    if cfg.env != args.env:
        raise ValueError(f"--preset: its env is {cfg.env!r}, not --env {args.env!r}")
    if args.samples < cfg.num_codes:  # the Voronoi reference draws num_codes distinct centres
        raise ValueError(f"--samples: must be at least the preset's num_codes "
                         f"({cfg.num_codes}), got {args.samples}")
    env = envs_mjx.make(args.env, image_size=cfg.image_size)
    inner = env.inner
    cells_np = route_cells(inner.spec)
    cells = jnp.asarray(cells_np)
    n_cells = int(cells.shape[0])
    skew = args.near_share is not None
    if skew and not 0 < args.near_cells < n_cells:
        raise ValueError(f"--near-cells: must lie between 1 and {n_cells - 1} (the env's route "
                         f"has {n_cells} cells), got {args.near_cells}")
    t0 = time.perf_counter()
    if skew:
        c = args.near_cells
        n_near = int(round(args.near_share * args.samples))
        near_t, near_h = achieved_sets(make_rollouts(inner, cells[:c]), c, n_near,
                                       inner.observation_size)
        # the far cells' episodes, rolled out once for the skewed draws and the far-only one
        far_pool = achieved_pool(make_rollouts(inner, cells[c:]), n_cells - c,
                                 inner.observation_size)
        far_t, far_h = draw_sets(far_pool, args.samples - n_near)
        train_states = jnp.concatenate([near_t, far_t])
        held_states = jnp.concatenate([near_h, far_h])
        far_only = draw_sets(far_pool, args.samples // 2)[1]
    else:
        train_states, held_states = achieved_sets(make_rollouts(inner, cells), n_cells,
                                                  args.samples, inner.observation_size)
    render = jax.jit(lambda s: jax.lax.map(env.render_state, s, batch_size=256))
    pool, held = render(train_states), render(held_states)
    train_xy, held_xy = np.asarray(train_states[:, :2]), np.asarray(held_states[:, :2])
    if skew:
        far_img, far_xy = render(far_only), np.asarray(far_only[:, :2])
    print(f"{pool.shape[0] + held.shape[0] + (far_img.shape[0] if skew else 0)} images rendered "
          f"({time.perf_counter() - t0:.0f} s)", flush=True)

    vq = make_vq(cfg, env)
    key = jax.random.PRNGKey(args.seed)
    k_init, k_data, k_train, k_vor, k_perm = jax.random.split(key, 5)
    state = vq.init(k_init)
    if cfg.vq_data_init > 0.5:
        state = jax.jit(vq.init_codebook_from_data)(state, pool[:512], k_data)
    n_pool = pool.shape[0]

    @jax.jit
    def step(st, k):
        return vq.update(st, pool[jax.random.randint(k, (cfg.vq_batch_size,), 0, n_pool)],
                         cfg.vq_lr)

    @jax.jit
    def resample(st, k):
        ko, kd = jax.random.split(k)
        recent = pool[jax.random.randint(ko, (min(cfg.kde_samples, 4096),), 0, n_pool)]
        return vq.resample_dead_codes(st, recent, kd)

    quantize = jax.jit(lambda st, x: jax.lax.map(lambda b: vq.quantize(st, b)[0], x,
                                                 batch_size=256))
    recon = jax.jit(lambda st, x: jnp.mean(jax.lax.map(  # per-image pixel MSE, 64 at a time
        lambda o: jnp.mean((vq.reconstruct(st, o) - o.astype(jnp.float32)) ** 2), x,
        batch_size=64)))
    held_rec = held[:512]
    held_f = np.asarray(held, np.float32)
    mean_mse = float(np.mean((held_f - held_f.mean(0)) ** 2))
    centres = train_xy[np.asarray(jax.random.choice(k_vor, n_pool, (cfg.num_codes,), replace=False))]
    vor = np.argmin(np.linalg.norm(held_xy[:, None] - centres[None], axis=-1), axis=1)
    voronoi_r2 = xy_r2(held_xy, vor)[0]
    perm = np.asarray(jax.random.permutation(k_perm, args.samples))

    def read(st, u, loss):
        codes = np.asarray(quantize(st, held))
        r2, within = xy_r2(held_xy, codes)
        chance = xy_r2(held_xy, codes[perm])[0]
        mse = float(recon(st, held_rec))
        row = dict(updates=u, codes_used=int(len(np.unique(codes))), xy_r2=r2, chance_r2=chance,
                   within_code_xy=within, recon_vs_mean_image=mse / mean_mse, train_recon=loss)
        print(f"{u:6d} updates: codes {row['codes_used']:3d}  xy_r2 {r2:.3f} (chance {chance:.3f})"
              f"  within-code x-y {within:.2f}  recon/mean-image {row['recon_vs_mean_image']:.3f}",
              flush=True)
        if skew:
            row.update(landmark_reads(st, codes[held_xy_near]))
            print("        " + "  ".join(
                f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                for k, v in row.items() if k.startswith(("far", "landmarks"))), flush=True)
        return row

    def in_near(xy):
        """Whether each x-y lies nearest one of the first ``--near-cells`` route cells."""
        return np.argmin(np.linalg.norm(xy[:, None] - cells_np[None], axis=-1), 1) < args.near_cells

    if skew:
        held_xy_near = in_near(held_xy)
        n_cand = min(2048, n_pool)  # the trainer's landmark_candidates of the presets
        ci = np.asarray(jax.random.choice(jax.random.fold_in(k_perm, 3), n_pool, (n_cand,),
                                          replace=False))  # a draw of the skewed pool
        cand, cand_xy = pool[ci], train_xy[ci]
        cand_near = in_near(cand_xy)
        nearest_d2 = jax.jit(lambda st, x: jax.lax.map(
            lambda b: vq._nearest(st.codebook, vq.encode(st, b)), x, batch_size=256))
        pick = jax.jit(lambda k, c: pick_per_code(k, c, cfg.num_codes))

    def landmark_reads(st, near_codes):
        cc, cd2 = (np.asarray(a) for a in nearest_d2(st, cand))
        random_pick = np.asarray(pick(jax.random.fold_in(k_perm, 7), jnp.asarray(cc)))
        return far_landmark_reads(cc, cd2, cand_xy, cand_near, random_pick,
                                  np.asarray(quantize(st, far_img)), far_xy, near_codes)

    rows = [read(state, 0, None)]
    t = time.perf_counter()
    losses = []
    for u, k in enumerate(jax.random.split(k_train, args.updates), start=1):
        state, m = step(state, k)
        losses.append(float(m["recon"]))
        if cfg.vq_resample_every and u % cfg.vq_resample_every == 0 and u < args.updates:
            state = resample(state, jax.random.fold_in(k, 1))
        if u % args.eval_every == 0 or u == args.updates:
            rows.append(read(state, u, float(np.mean(losses[-args.eval_every:]))))
    train_s = time.perf_counter() - t
    xy_spread = float(np.mean(np.linalg.norm(held_xy - held_xy.mean(0), axis=1)))
    print(f"reference: a Voronoi code of {cfg.num_codes} x-y centres reaches xy_r2 {voronoi_r2:.3f};"
          f" the held-out images lie a mean {xy_spread:.2f} from their mean x-y; "
          f"{args.updates} updates in {train_s:.0f} s", flush=True)
    meta = dict(env=args.env, preset=args.preset or args.env, samples=args.samples,
                updates=args.updates, batch=cfg.vq_batch_size, lr=cfg.vq_lr,
                num_codes=cfg.num_codes, code_dim=cfg.code_dim,
                resample_every=cfg.vq_resample_every, conv_dtype=cfg.conv_dtype,
                near_share=args.near_share, near_cells=args.near_cells if skew else None,
                voronoi_r2=voronoi_r2, xy_spread=xy_spread, mean_image_mse=mean_mse,
                train_s=train_s)
    save_results(args.out, rows, **meta)
    return dict(meta, rows=rows)


if __name__ == "__main__":
    main()
