"""FLOPs and bytes moved per gradient update, by XLA's own cost analysis (no timing).

    python benchmarks/update_cost.py --preset PointNMaze
    python benchmarks/update_cost.py --preset PointNMaze --set activation_dtype=bfloat16 \
        --out benchmarks/results/update_cost_pointn_cpu_bf16.json

For one member of the preset's trainer it lowers the agent updates (agent critic, graph
critic, actor on schedule: ``component_speed.py``'s ``agent_unrolled`` piece, one block of
``actor_every`` updates) and the VQ-VAE updates (``vq``), and reports XLA's
``cost_analysis()`` per update: ``flops`` and ``bytes accessed`` of the lowered, not yet
optimised HLO (the same on every backend: each operation counted on its own, before fusion)
and of the program compiled for this backend (after its fusion and its own lowering of each
op: a CPU's differs from a GPU's, and on a CPU it counted more bytes than the unfused HLO).
XLA counts a loop body once whatever its trip count, so the agent's count is divided by the
``actor_every`` updates of its scanned block and the VQ-VAE's (a scan of single updates) by 1.
A backend without a cost model (``cost_analysis()`` None) gives NaN. Why: on an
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
    c = (c[0] if c else None) if isinstance(c, (list, tuple)) else c
    if not c:
        return {"flops": float("nan"), "bytes": float("nan")}
    return {"flops": float(c.get("flops", float("nan"))),
            "bytes": float(c.get("bytes accessed", float("nan")))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="PointNMaze")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()

    import jax

    from benchmarks.component_speed import build_pieces
    from benchmarks.trainer_speed import trainers_by_members
    from cqm_jax import config

    overrides = dict(kv.split("=", 1) for kv in args.set)
    base = config.from_dict(overrides, config.load_preset(args.preset))
    (n, cfg, tr, hp), = trainers_by_members(base, [1])
    block = cfg.actor_every  # one scanned block of the unrolled schedule
    fns, fn_args = build_pieces(tr, cfg, n, hp, block)
    rows = []
    for piece, per_body in (("agent_unrolled", block), ("vq", 1)):
        lowered = jax.jit(fns[piece]).lower(*fn_args)
        pre, post = _cost(lowered), _cost(lowered.compile())
        rows.append(dict(piece=piece, updates_per_counted_body=per_body,
                         gflop_per_update=pre["flops"] / per_body / 1e9,
                         gb_per_update_unfused=pre["bytes"] / per_body / 1e9,
                         gb_per_update_compiled=post["bytes"] / per_body / 1e9,
                         backend=jax.default_backend()))
    print(f"{args.preset} {overrides or ''}: per update of one member (XLA cost analysis)")
    print("| piece | GFLOP | GB moved, unfused HLO | GB moved, compiled here | FLOP per byte (unfused) |")
    print("|---|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['piece']} | {r['gflop_per_update']:.2f} | {r['gb_per_update_unfused']:.3f} | "
              f"{r['gb_per_update_compiled']:.3f} | "
              f"{r['gflop_per_update'] / max(r['gb_per_update_unfused'], 1e-12):.1f} |")
    save_results(args.out, rows, preset=args.preset, overrides=overrides)


if __name__ == "__main__":
    main()
