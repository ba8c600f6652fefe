"""How many VQ codes the first iterations use, with and without ``early_resample``.

    python benchmarks/vq_warmup.py --preset PointNMaze --seeds 4 --iters 2 --out r.json
    python benchmarks/vq_warmup.py --preset PointNMaze --seeds 4 --iters 2 --set early_resample=1

Runs the real trainer chunk (one iteration per chunk) with the agent's updates cut to a handful
(``updates_per_step`` 0.001; the VQ-VAE keeps its full ``vq_updates_per_step``), so that a CPU
can do it in minutes: the first iteration is the random phase, where the agent acts at random
anyway, so its VQ numbers are those of a full run (up to float differences between machines);
later iterations act with an untrained agent. Prints and saves, per iteration and member, the
mean over the iteration's VQ updates of the active codes (codes assigned in a batch of 256),
the perplexity and the reconstruction error.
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
    ap.add_argument("--preset", default="PointNMaze")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--iters", type=int, default=2)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.seeds < 1 or args.iters < 1:
        raise ValueError(f"--seeds and --iters must be >= 1, got {args.seeds}, {args.iters}")

    import jax
    import numpy as np

    from benchmarks.trainer_speed import compiled_chunk, trainers_by_members
    from cqm_jax import config

    overrides = {"updates_per_step": "0.001", **dict(kv.split("=", 1) for kv in args.set),
                 "iters_per_chunk": "1"}
    base = config.from_dict(overrides, config.load_preset(args.preset))
    (n, cfg, tr, hp), = trainers_by_members(base, [args.seeds])
    compiled, state, hp, _ = compiled_chunk(tr, hp, jax.random.key(cfg.seed))
    rows = []
    for it in range(args.iters):
        t = time.perf_counter()
        state, met = compiled(state, hp)
        met = jax.device_get(met)
        row = dict(iteration=it, seconds=time.perf_counter() - t,
                   **{k: np.asarray(met["vq_" + k][0], np.float64).round(3).tolist()
                      for k in ("active_codes", "perplexity", "recon")})
        rows.append(row)
        print(f"iteration {it}: active codes {row['active_codes']} perplexity "
              f"{row['perplexity']} recon {row['recon']} ({row['seconds']:.0f} s)", flush=True)
    save_results(args.out, rows, preset=args.preset, overrides=overrides, members=n,
                 early_resample=cfg.early_resample, vq_data_init=cfg.vq_data_init)


if __name__ == "__main__":
    main()
