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

``--xy-spread R1,R2,...`` (session 11) asks where the landmarks lie instead: for each R the
observations' x-y are shifted by uniform offsets in [-R, R]^2 (synthetic: the random-action body
states of an agent that has explored a square of half-side R; R 0 is the data as collected),
the data-initialised VQ-VAE is trained on them as above, and it reports the x-y share of the
data's variance, the x-y reconstruction error against predicting the mean x-y, and the spread
(RMS and max distance from the data's mean x-y) of the decoded codes psi(e_k) (the paper's
landmarks, ``stored_landmarks: 0``) and of one stored observation per used code
(``stored_landmarks: 1``), next to the data's own.

    python benchmarks/vq_init.py --preset AntUMaze --seeds 1 --updates 2000 --xy-spread 0,1.5,3,6
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402


def random_rollout_obs(env, n: int, key):
    """The observations of ``n`` episodes of ``env`` under uniform random actions (the
    trainer's random phase), resets included: ``(n * (horizon + 1), *observation shape)``
    (images keep theirs)."""
    import jax
    import jax.numpy as jnp

    shape = tuple(getattr(env, "observation_shape", (env.observation_size,)))

    @jax.jit
    def rollout(key):
        k_reset, k_act = jax.random.split(key)
        state = jax.vmap(lambda k: env.reset(k, None))(jax.random.split(k_reset, n))

        def step(s, k):
            a = jax.random.uniform(k, (n, env.action_size), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.obs
        _, obs = jax.lax.scan(step, state, jax.random.split(k_act, env.horizon))
        return jnp.concatenate([state.obs[None], obs]).reshape((-1,) + shape)

    return rollout(key)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="AntUMaze")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--out", default=None)
    ap.add_argument("--xy-spread", default=None,
                    help="comma list of half-sides R: report the landmarks' x-y spread instead")
    args = ap.parse_args()
    if args.seeds < 1 or args.updates < 11:
        raise ValueError(f"--seeds must be >= 1 and --updates >= 11, got {args.seeds}, "
                         f"{args.updates}")

    import jax
    import numpy as np

    from cqm_jax import config
    from cqm_jax.train import make_env
    from cqm_jax.vqvae import make_vqvae

    cfg = config.load_preset(args.preset)
    if config.is_image_env(cfg.env):
        raise ValueError(f"--preset: state envs only, got {args.preset!r}")
    env = make_env(cfg)
    n = cfg.num_envs

    t = time.perf_counter()
    obs = random_rollout_obs(env, n, jax.random.key(cfg.seed))
    obs.block_until_ready()
    print(f"{args.preset}: {obs.shape[0]} random-action observations ({time.perf_counter() - t:.0f} s)",
          flush=True)

    vq = make_vqvae(env.observation_size, cfg.num_codes, cfg.code_dim, cfg.vq_hidden)
    batch = cfg.vq_batch_size

    @jax.jit
    def train(state, data, key):
        """``--updates`` VQ steps on batches drawn from ``data``: (state, per-step metrics)."""
        def step(s, k):
            idx = jax.random.randint(k, (batch,), 0, data.shape[0])
            return vq.update(s, data[idx], cfg.vq_lr)
        return jax.lax.scan(step, state, jax.random.split(key, args.updates))

    init_from_data = jax.jit(vq.init_codebook_from_data)

    def data_init(state, data, seed):
        """``vq_data_init: 1``: the codebook from 4,096 (or all) of ``data``."""
        pick = jax.random.choice(jax.random.key(200 + seed), data.shape[0],
                                 (min(4096, data.shape[0]),), replace=False)
        return init_from_data(state, data[pick], jax.random.key(300 + seed))

    if args.xy_spread is not None:
        spreads = [float(v) for v in args.xy_spread.split(",")]
        if any(r < 0 for r in spreads):
            raise ValueError(f"--xy-spread: half-sides must be >= 0, got {args.xy_spread!r}")
        return _spread(args, cfg, vq, obs, train, data_init, spreads)
    at = sorted({0, 10, 100, args.updates // 2, args.updates - 1} & set(range(args.updates)))
    rows = []
    for seed in range(args.seeds):
        for from_data in (0, 1):
            state = vq.init(jax.random.key(100 + seed))
            if from_data:
                state = data_init(state, obs, seed)
            t = time.perf_counter()
            _, m = train(state, obs, jax.random.key(400 + seed))
            m = jax.device_get(m)
            row = dict(seed=seed, vq_data_init=from_data, seconds=time.perf_counter() - t,
                       active_codes_at={str(i): int(m["active_codes"][i]) for i in at},
                       active_codes_last100=float(np.mean(m["active_codes"][-100:])),
                       commit_first=float(m["commit"][0]), commit_last=float(m["commit"][-1]),
                       recon_first=float(m["recon"][0]), recon_last=float(m["recon"][-1]))
            rows.append(row)
            print(f"seed {seed} vq_data_init {from_data}: active codes {row['active_codes_at']} "
                  f"(last 100 mean {row['active_codes_last100']:.1f}), commitment "
                  f"{row['commit_first']:.3g} -> {row['commit_last']:.3g}, recon "
                  f"{row['recon_first']:.3f} -> {row['recon_last']:.3f}", flush=True)
    save_results(args.out, rows, preset=args.preset, updates=args.updates,
                 observations=int(obs.shape[0]), vq_batch_size=batch, vq_lr=cfg.vq_lr)


def _spread(args, cfg, vq, obs, train, data_init, spreads):
    """The ``--xy-spread`` report (module doc)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cqm_jax.trainer import pick_per_code

    quantize, decode = jax.jit(vq.quantize), jax.jit(vq.decode_codes)
    reconstruct = jax.jit(vq.reconstruct)
    rows = []
    for r in spreads:
        for seed in range(args.seeds):
            off = jax.random.uniform(jax.random.key(500 + seed), (obs.shape[0], 2),
                                     minval=-r, maxval=r)
            data = obs.at[:, :2].add(off)
            state = data_init(vq.init(jax.random.key(100 + seed)), data, seed)
            state, _ = train(state, data, jax.random.key(400 + seed))
            codes = np.asarray(quantize(state, data)[0])
            used = np.unique(codes)
            xy = np.asarray(data[:, :2])
            centre = xy.mean(0)
            recon = np.asarray(reconstruct(state, data))[:, :2]
            decoded = np.asarray(decode(state))[used, :2]
            winner = np.asarray(pick_per_code(jax.random.key(600 + seed), jnp.asarray(codes),
                                              cfg.num_codes))
            stored = xy[winner[winner >= 0]]
            rms = lambda p: float(np.sqrt(np.mean(np.sum((p - centre) ** 2, 1))))
            far = lambda p: float(np.max(np.linalg.norm(p - centre, axis=1)))
            var = np.var(np.asarray(data), 0)
            row = dict(xy_half_side=r, seed=seed, used_codes=int(used.size),
                       xy_variance_share=float(var[:2].sum() / var.sum()),
                       xy_recon_mse=float(np.mean(np.sum((recon - xy) ** 2, 1))),
                       xy_mean_predictor_mse=float(np.mean(np.sum((xy - centre) ** 2, 1))),
                       data_rms=rms(xy), data_max=far(xy),
                       decoded_rms=rms(decoded), decoded_max=far(decoded),
                       stored_rms=rms(stored), stored_max=far(stored))
            rows.append(row)
            print(f"R {r:g} seed {seed}: codes {row['used_codes']}, x-y variance share "
                  f"{row['xy_variance_share']:.3f}, x-y recon {row['xy_recon_mse']:.3f} (mean "
                  f"predictor {row['xy_mean_predictor_mse']:.3f}); distance from the mean x-y, "
                  f"RMS / max: data {row['data_rms']:.2f} / {row['data_max']:.2f}, decoded "
                  f"codes {row['decoded_rms']:.2f} / {row['decoded_max']:.2f}, stored "
                  f"{row['stored_rms']:.2f} / {row['stored_max']:.2f}", flush=True)
    save_results(args.out, rows, preset=args.preset, updates=args.updates,
                 observations=int(obs.shape[0]), report="xy_spread")


if __name__ == "__main__":
    main()
