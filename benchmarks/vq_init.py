"""The VQ-VAE's first updates from an N(0, 1) codebook against a data-drawn one, on the
observations of a preset's random-action rollouts (what its first iteration trains on).

    python benchmarks/vq_init.py --preset AntUMaze --seeds 3 --updates 2000 --out r.json

Collects ``num_envs`` episodes of the preset's env with uniform random actions (the trainer's
random phase), then, per seed, trains the preset's VQ-VAE (``vq_hidden``, ``num_codes``,
``code_dim``, ``vq_lr``, ``vq_batch_size``) for ``--updates`` steps on batches drawn from them,
starting once from ``VQVAE.init`` (N(0, 1) codes: ``vq_data_init: 0``) and once after
``VQVAE.init_codebook_from_data`` on 4,096 of them (``vq_data_init: 1``). Prints and saves the
active codes (codes assigned in a batch) at a few update counts, the commitment loss and the
reconstruction (fraction of variance unexplained). The real trainer's first iteration is this
plus its interleaved agent updates, which do not touch the VQ-VAE.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="AntUMaze")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.seeds < 1 or args.updates < 11:
        raise ValueError(f"--seeds must be >= 1 and --updates >= 11, got {args.seeds}, "
                         f"{args.updates}")

    import jax
    import jax.numpy as jnp
    import numpy as np

    from cqm_jax import config
    from cqm_jax.train import make_env
    from cqm_jax.vqvae import make_vqvae

    cfg = config.load_preset(args.preset)
    if config.is_image_env(cfg.env):
        raise ValueError(f"--preset: state envs only, got {args.preset!r}")
    env = make_env(cfg)
    n = cfg.num_envs

    @jax.jit
    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(lambda k: env.reset(k, None))(jax.random.split(k_reset, n))

        def step(s, k):
            a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.obs
        _, obs = jax.lax.scan(step, state, jax.random.split(k_act, env.horizon))
        return jnp.concatenate([state.obs[None], obs]).reshape(-1, env.observation_size)

    t = time.perf_counter()
    obs = rollout(jax.random.key(cfg.seed))
    obs.block_until_ready()
    print(f"{args.preset}: {obs.shape[0]} random-action observations ({time.perf_counter() - t:.0f} s)",
          flush=True)

    vq = make_vqvae(env.observation_size, cfg.num_codes, cfg.code_dim, cfg.vq_hidden)
    batch = cfg.vq_batch_size

    @jax.jit
    def train(state, key):
        def step(s, k):
            idx = jax.random.randint(k, (batch,), 0, obs.shape[0])
            return vq.update(s, obs[idx], cfg.vq_lr)
        return jax.lax.scan(step, state, jax.random.split(key, args.updates))

    init_from_data = jax.jit(vq.init_codebook_from_data)
    at = sorted({0, 10, 100, args.updates // 2, args.updates - 1} & set(range(args.updates)))
    rows = []
    for seed in range(args.seeds):
        for data_init in (0, 1):
            state = vq.init(jax.random.key(100 + seed))
            if data_init:
                pick = jax.random.choice(jax.random.key(200 + seed), obs.shape[0],
                                         (min(4096, obs.shape[0]),), replace=False)
                state = init_from_data(state, obs[pick], jax.random.key(300 + seed))
            t = time.perf_counter()
            _, m = train(state, jax.random.key(400 + seed))
            m = jax.device_get(m)
            row = dict(seed=seed, vq_data_init=data_init, seconds=time.perf_counter() - t,
                       active_codes_at={str(i): int(m["active_codes"][i]) for i in at},
                       active_codes_last100=float(np.mean(m["active_codes"][-100:])),
                       commit_first=float(m["commit"][0]), commit_last=float(m["commit"][-1]),
                       recon_first=float(m["recon"][0]), recon_last=float(m["recon"][-1]))
            rows.append(row)
            print(f"seed {seed} vq_data_init {data_init}: active codes {row['active_codes_at']} "
                  f"(last 100 mean {row['active_codes_last100']:.1f}), commitment "
                  f"{row['commit_first']:.3g} -> {row['commit_last']:.3g}, recon "
                  f"{row['recon_first']:.3f} -> {row['recon_last']:.3f}", flush=True)
    save_results(args.out, rows, preset=args.preset, updates=args.updates,
                 observations=int(obs.shape[0]), vq_batch_size=batch, vq_lr=cfg.vq_lr)


if __name__ == "__main__":
    main()
