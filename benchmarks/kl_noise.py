"""How noisy is Eq. 6's KL, and so alpha, for one fixed state of a run? (CPU is fine.)

alpha swings between ~0 and 1 from one refit to the next in the point-maze runs (the KL
crosses the threshold of 21 for beta -20, kappa 1 back and forth). This separates the two causes: the Monte-Carlo
estimate itself (the same VQ buffer, other PRNG keys) and the data changing between refits
(the KL of consecutive rows of ``metrics.jsonl``). For each member of a run's last checkpoint
it redraws the trainer's KL (``Trainer.state_kl``, what ``Trainer._rebuild`` calls: achieved
and final-goal examples from the VQ buffer, ``curriculum.kde_kl``) with ``--repeats`` keys at each ``--samples`` size
(the run's own ``kde_samples`` is always among them), and prints the spread of KL and alpha.

``--kde-repeats`` gives the trainer's ``kde_repeats`` values to try: each redraw is then the mean
of that many estimates (``Trainer.state_kl``'s ``repeats``); the run's own value is always among
them. (A run dir from before session 9 has no ``kde_repeats`` in its config.json and reads as
the new default, 4, though its rows used 1.)

    python benchmarks/kl_noise.py RUN_DIR --repeats 32 --samples 500,2000,8000 --out kl.json
    python benchmarks/kl_noise.py RUN_DIR --samples 2000 --kde-repeats 1,4 --out kl.json
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from benchmarks.results_io import load_run  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--repeats", type=int, default=32)
    ap.add_argument("--samples", default="500,2000,8000",
                    help="comma list of KDE sample counts (each <= the VQ buffer's rows)")
    ap.add_argument("--kde-repeats", default="1",
                    help="comma list of kde_repeats values (estimates averaged per redraw)")
    ap.add_argument("--step", type=int, default=None,
                    help="checkpoint step (chunks done; default the latest)")
    ap.add_argument("--out", default=None, help="JSON file for the table")
    args = ap.parse_args()
    sizes = [int(s) for s in args.samples.split(",") if s]
    kde_repeats = [int(s) for s in args.kde_repeats.split(",") if s]
    if not kde_repeats or min(kde_repeats) < 1:
        raise ValueError(f"--kde-repeats: needs positive counts, got {args.kde_repeats!r}")
    if args.repeats < 2:
        raise ValueError(f"--repeats: needs at least 2, got {args.repeats}")
    if not sizes or min(sizes) < 1:
        raise ValueError(f"--samples: needs positive counts, got {args.samples!r}")

    import jax

    from cqm_jax.train import open_run, restore_run_state

    cfg, labels, hp, env, trainer = open_run(args.run_dir)
    sizes = sorted(set(sizes) | {cfg.kde_samples})  # always the run's own sample count
    kde_repeats = sorted(set(kde_repeats) | {cfg.kde_repeats})  # and its own repeats
    if trainer.image:
        raise ValueError(f"run_dir: {args.run_dir!r} is an image run; this script reads state runs")
    state, _ = restore_run_state(args.run_dir, trainer, step=args.step)
    rows_in_buffer = int(state.members.vq_buffer.obs.shape[1] * state.members.vq_buffer.obs.shape[2])
    if max(sizes) > rows_in_buffer:
        raise ValueError(f"--samples: {max(sizes)} exceeds the VQ buffer's {rows_in_buffer} rows")

    def kl_of(m, h, key, n, r):  # the trainer's own KL (Trainer.state_kl) at n samples
        k_achieved, k_like, k_final = jax.random.split(key, 3)
        kl = trainer.state_kl(m.vq_buffer, k_achieved, k_like, k_final, n, h["kde_bandwidth"], r,
                              h["alpha_per_goal"])
        return kl, trainer._alpha(kl, h)

    table = []
    for n, r in [(n, r) for n in sizes for r in kde_repeats]:
        per_key = jax.vmap(lambda m, h, k: kl_of(m, h, k, n, r), in_axes=(0, 0, None))
        # one key after another (lax.map): vmapped over 32 keys the KDEs outgrow a 24 GB CPU
        f = jax.jit(lambda ms, h, ks: jax.lax.map(lambda k: per_key(ms, h, k), ks))
        kl, alpha = jax.device_get(f(state.members, hp, jax.random.split(jax.random.key(11),
                                                                         args.repeats)))
        for i, lab in enumerate(labels):
            k, a = np.asarray(kl[:, i]), np.asarray(alpha[:, i])
            table.append({"member": lab, "samples": n, "kde_repeats": r,
                          "kl_mean": float(np.mean(k)),
                          "kl_std": float(np.std(k)), "kl_min": float(np.min(k)),
                          "kl_max": float(np.max(k)), "alpha_min": float(np.min(a)),
                          "alpha_max": float(np.max(a)), "alpha_share_ge_0.9": float(np.mean(a >= 0.9))})

    # the data's part: KL of consecutive refits in the run (the 10 rows up to this state)
    _, rows = load_run(args.run_dir)
    rows = [r for r in rows if r["env_steps"] <= int(state.env_steps)]
    recent = np.asarray([r["kl"] for r in rows[-10:]], np.float64)
    print(f"run {args.run_dir} at {int(state.env_steps)} env steps, {args.repeats} keys per size;"
          f" the run's own kde_samples: {cfg.kde_samples}, kde_repeats: {cfg.kde_repeats}"
          " (its logged KL rows used them)")
    print(f"{'member':28} {'samples':>7} {'reps':>4} {'KL mean':>8} {'std':>6} {'min':>6} {'max':>6} "
          f"{'alpha min':>9} {'max':>5} {'>=0.9':>6}")
    for t in table:
        print(f"{t['member']:28} {t['samples']:7d} {t['kde_repeats']:4d} {t['kl_mean']:8.1f} {t['kl_std']:6.1f} "
              f"{t['kl_min']:6.1f} {t['kl_max']:6.1f} {t['alpha_min']:9.2f} {t['alpha_max']:5.2f} "
              f"{t['alpha_share_ge_0.9']:6.2f}")
    print("KL of the run's 10 rows up to this state (one refit each), per member:")
    for i, lab in enumerate(labels):
        print(f"  {lab:26} " + " ".join(f"{x:5.1f}" for x in recent[:, i]))
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"run_dir": args.run_dir, "env_steps": int(state.env_steps),
                       "run_kde_samples": cfg.kde_samples, "run_kde_repeats": cfg.kde_repeats,
                       "repeats": args.repeats, "rows": table,
                       "run_kl_last_rows": recent.tolist(), "labels": labels}, fh, indent=1)


if __name__ == "__main__":
    main()
