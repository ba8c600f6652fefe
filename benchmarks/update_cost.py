"""FLOPs and bytes moved per gradient update, by XLA's own cost analysis (no timing).

    python benchmarks/update_cost.py --preset PointNMaze
    python benchmarks/update_cost.py --preset PointNMaze --set activation_dtype=bfloat16 \
        --out benchmarks/results/update_cost_pointn_cpu_bf16.json

For one member of the preset's trainer it lowers ``--steps`` agent updates (agent critic, graph
critic, actor on schedule: ``component_speed.py``'s ``agent_unrolled`` piece) and as many
VQ-VAE updates (``vq``), and reports XLA's ``cost_analysis()`` per update: ``flops`` and
``bytes accessed`` of the lowered, not yet optimised HLO (the same on every backend: each
operation counted on its own, before fusion, so an upper bound on the traffic) and of the
program compiled for this backend (after its fusion; a CPU's differs from a GPU's). Why: on an
H100 the 16-member program is device-bound (benchmarks/results/speed_levers_h100_session6/), and
bytes per FLOP say whether memory bandwidth or arithmetic bounds it. The update's cost grows
linearly in members under vmap, so one member is enough.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402


def _cost(stage) -> dict:
    c = stage.cost_analysis()
    c = c[0] if isinstance(c, (list, tuple)) else c
    return {"flops": float(c.get("flops", 0.0)), "bytes": float(c.get("bytes accessed", 0.0))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="PointNMaze")
    ap.add_argument("--steps", type=int, default=2, help="updates lowered per piece (>= 2: one "
                    "actor step per two updates)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    if args.steps < 2 or args.steps % 2:
        raise ValueError(f"--steps must be an even number >= 2, got {args.steps}")

    import jax

    from benchmarks.component_speed import build_pieces
    from benchmarks.trainer_speed import trainers_by_members
    from cqm_jax import config

    overrides = dict(kv.split("=", 1) for kv in args.set)
    base = config.from_dict(overrides, config.load_preset(args.preset))
    (n, cfg, tr, hp), = trainers_by_members(base, [1])
    fns, fn_args = build_pieces(tr, cfg, n, hp, args.steps)
    rows = []
    for piece in ("agent_unrolled", "vq"):
        lowered = jax.jit(fns[piece]).lower(*fn_args)
        pre, post = _cost(lowered), _cost(lowered.compile())
        rows.append(dict(piece=piece, gflop_per_update=pre["flops"] / args.steps / 1e9,
                         gb_per_update_unfused=pre["bytes"] / args.steps / 1e9,
                         gb_per_update_compiled=post["bytes"] / args.steps / 1e9,
                         backend=jax.default_backend()))
    print(f"{args.preset} {overrides or ''}: per update of one member (XLA cost analysis)")
    print("| piece | GFLOP | GB moved, unfused HLO | GB moved, compiled here | FLOP per byte (unfused) |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['piece']} | {r['gflop_per_update']:.2f} | {r['gb_per_update_unfused']:.3f} | "
              f"{r['gb_per_update_compiled']:.3f} | "
              f"{r['gflop_per_update'] / max(r['gb_per_update_unfused'], 1e-12):.1f} |")
    save_results(args.out, rows, preset=args.preset, overrides=overrides, steps=args.steps)


if __name__ == "__main__":
    main()
