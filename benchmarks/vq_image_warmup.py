"""The image VQ-VAE's first two iterations on random-action images: how many codes survive.

    python benchmarks/vq_image_warmup.py --preset PointSpiralMaze-Viz --seeds 8 --updates 4000 \\
        --set conv_dtype=bfloat16 --out r.json

Why (session 43): every -Viz run on a GPU so far used ~1 code over its first iteration's 4,000
VQ updates (``vq_active_codes`` 1.02-1.07 at 4k env steps); most recovered to 24-74 codes in the
second iteration, after the first iteration's dead-code resampling (``early_resample``), but a
PointSpiralMaze-Viz seed on an H200 kept one code (and so one graph node) for its whole 88k.

What it runs, per seed, the trainer's VQ steps of its first two iterations without the agent:
``num_envs`` episodes of uniform random actions (the random phase), then

1. ``vq_data_init``: the codebook from ``kde_samples`` of those images
   (``VQVAE.init_codebook_from_data``);
2. ``--updates`` VQ updates on batches of ``vq_batch_size`` drawn from them (phase A: the first
   iteration's);
3. ``early_resample``: the codes phase A left unused re-drawn from ``kde_samples`` images by the
   resampling rule (``VQVAE.resample_dead_codes``);
   With ``vq_resample_every`` R > 0 (``--set vq_resample_every=R``), phases A and B also
   resample the codes unused over every R updates, as the trainer's iterations then do.
4. ``--updates`` more (phase B: the second iteration's; the trainer's second iteration trains
   on the agent's first episodes as well, here on the same random ones).

Reports per seed and phase the mean active codes (codes assigned in a batch) over the first 10
updates, the whole phase and its last 100; the reconstruction at the phase's end; and, after
phase A, where the encoder outputs z_e of ``kde_samples`` images lie: the share of them whose
nearest other z_e (the candidates a resample draws codes from) lies nearer than the codebook's
nearest code (``nearer_sample_share``; ~0 means a resampled code loses every image to the codes
already there, so resampling cannot bring codes back).

``--set KEY=VALUE`` overrides the preset (e.g. ``conv_dtype=bfloat16``, the -Viz calls' choice).
Seeds run one after another (vmapped seeds would turn the convolutions grouped, slow on a GPU).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402
from benchmarks.vq_init import random_rollout_obs  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="PointSpiralMaze-Viz")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--updates", type=int, default=4000)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.seeds < 1 or args.updates < 100:
        raise ValueError(f"--seeds must be >= 1 and --updates >= 100, got {args.seeds}, "
                         f"{args.updates}")
    for kv in args.set:
        if "=" not in kv:
            raise ValueError(f"--set: expected KEY=VALUE, got {kv!r}")

    import jax
    import jax.numpy as jnp
    import numpy as np

    from cqm_jax import config
    from cqm_jax.train import make_env
    from cqm_jax.trainer import make_vq

    cfg = config.from_dict(dict(kv.split("=", 1) for kv in args.set),
                           config.load_preset(args.preset))
    if not config.is_image_env(cfg.env):
        raise ValueError(f"--preset: image envs only (vq_init.py does state envs), "
                         f"got {args.preset!r}")
    env = make_env(cfg)
    vq = make_vq(cfg, env)
    n, batch, n_recent, updates = cfg.num_envs, cfg.vq_batch_size, min(cfg.kde_samples, 4096), \
        args.updates

    def recent(data, key, size=n_recent):
        return data[jax.random.randint(key, (size,), 0, data.shape[0])]

    @jax.jit
    def phase(state, data, key):
        """One iteration's VQ updates as the trainer runs them (``VQVAE.update_steps``, with
        the periodic resampling of ``vq_resample_every``)."""
        k_upd, k_res = jax.random.split(key)
        return vq.update_steps(state, k_upd, updates, lambda k: recent(data, k, batch), cfg.vq_lr,
                               resample_every=cfg.vq_resample_every,
                               draw_recent=lambda k: recent(data, k), resample_key=k_res)

    @jax.jit
    def nearer_sample_share(state, sample):
        z = vq.encode(state, sample)
        _, d_code = vq._nearest(state.codebook, z)
        cross = jnp.matmul(z, z.T, precision=jax.lax.Precision.HIGHEST)
        sq = jnp.sum(z ** 2, -1)
        d_z = sq[:, None] - 2 * cross + sq[None]
        d_z = jnp.where(jnp.eye(z.shape[0], dtype=bool), jnp.inf, d_z)
        return jnp.mean(jnp.min(d_z, 1) < d_code)

    init_from_data, resample = jax.jit(vq.init_codebook_from_data), jax.jit(vq.resample_dead_codes)
    t = time.perf_counter()
    data = jax.block_until_ready(random_rollout_obs(env, n, jax.random.key(cfg.seed)))
    print(f"{args.preset}: {data.shape[0]} random-action images ({time.perf_counter() - t:.0f} s); "
          f"{updates} updates a phase, batch {batch}, conv_dtype {cfg.conv_dtype}, "
          f"vq_resample_every {cfg.vq_resample_every}", flush=True)

    def summary(m):
        a = np.asarray(m["active_codes"], np.float64)
        return dict(active_first10=float(a[:10].mean()), active_mean=float(a.mean()),
                    active_last100=float(a[-100:].mean()), recon_end=float(m["recon"][-1]))

    rows = []
    for seed in range(args.first_seed, args.first_seed + args.seeds):
        k = jax.random.split(jax.random.key(1000 + seed), 6)
        t = time.perf_counter()
        state = init_from_data(vq.init(k[0]), recent(data, k[1]), k[2])
        state, m_a = phase(state, data, k[3])
        share = float(nearer_sample_share(state, recent(data, k[4])[:2048]))
        k_r = jax.random.split(k[4])
        if cfg.early_resample > 0.5:
            state = resample(state, recent(data, k_r[0]), k_r[1])
        state, m_b = phase(state, data, k[5])
        row = dict(seed=seed, seconds=time.perf_counter() - t, nearer_sample_share=share,
                   phase_a=summary(jax.device_get(m_a)), phase_b=summary(jax.device_get(m_b)))
        rows.append(row)
        a, b = row["phase_a"], row["phase_b"]
        print(f"seed {seed}: A active first10 {a['active_first10']:.1f} mean {a['active_mean']:.2f}"
              f" last100 {a['active_last100']:.1f} recon {a['recon_end']:.4f} | nearer-sample "
              f"share {share:.3f} | B first10 {b['active_first10']:.1f} mean "
              f"{b['active_mean']:.2f} last100 {b['active_last100']:.1f} recon "
              f"{b['recon_end']:.4f} ({row['seconds']:.0f} s)", flush=True)
    kept = [r["phase_b"]["active_mean"] for r in rows]
    print(f"phase B mean active codes per seed: {[round(v, 1) for v in kept]}; "
          f"seeds at <= 2: {sum(v <= 2 for v in kept)} of {len(kept)}")
    save_results(args.out, rows, preset=args.preset, updates=updates, images=int(data.shape[0]),
                 overrides=args.set, vq_batch_size=batch, vq_lr=cfg.vq_lr,
                 conv_dtype=cfg.conv_dtype)


if __name__ == "__main__":
    main()
