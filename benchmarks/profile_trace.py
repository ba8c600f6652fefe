"""What dominates a piece of the trainer on the device: a JAX profiler trace, summarised.

    python benchmarks/profile_trace.py --preset PointNMaze --members 16 --piece agent_unrolled \
        --out $OUT/profile_agent16.json
    python benchmarks/profile_trace.py --preset PointNMaze --members 4 --piece chunk --out $OUT/p.json
    python benchmarks/profile_trace.py --preset tiny --members 1 --piece agent_unrolled --steps 4  # CPU

The piece (one of ``benchmarks/component_speed.py``'s, or ``chunk``: one whole
``Trainer.train_chunk`` of ``--set iters_per_chunk=N`` iterations, default 1) is compiled and run
once, then run ``--repeats`` times under ``jax.profiler.trace(create_perfetto_trace=True)``. The
Perfetto JSON it writes is read back with the standard library: every complete event ("X") on a
device process (``/device:...``; on a CPU-only machine the host's XLA threads, whose events are
coarser) is summed by name. Printed and saved: the ``--top`` names by total time with their
count and share of the summed device time, the same time by kind (GEMM kernels, copies and
memsets, reductions, other fusions), and the wall time of the traced calls. The trace itself
stays in ``--trace-dir`` (TensorBoard / Perfetto can open it).
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import re
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402

KINDS = (  # first match wins; names as XLA:GPU / cuBLAS / CUTLASS kernels appear in traces
    ("gemm", re.compile(r"gemm|cublas|cutlass|xmma|matmul|\bdot|triton_gemm|sm\d+_", re.I)),
    ("copy/memset", re.compile(r"memcpy|memset|copy|dynamic[-_]update[-_]slice", re.I)),
    ("reduce", re.compile(r"reduce|scatter|sort", re.I)),
)


def kind_of(name: str) -> str:
    for kind, pattern in KINDS:
        if pattern.search(name):
            return kind
    return "other fusion"


def device_events(trace: dict) -> tuple[list[dict], str]:
    """Complete events of the trace's device processes, or (none there) of the host's
    non-Python threads; with which of the two it was."""
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    names = {e["pid"]: e.get("args", {}).get("name", "") for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e.get("tid")): e.get("args", {}).get("name", "") for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    device_pids = {pid for pid, n in names.items() if "/device:" in n}
    complete = [e for e in events if e.get("ph") == "X" and "dur" in e]
    if device_pids:
        return [e for e in complete if e["pid"] in device_pids], "device"
    host = [e for e in complete
            if threads.get((e["pid"], e.get("tid")), "") not in ("python", "")]
    return host, "host XLA threads (no device process in the trace)"


def summarise(events: list[dict], top: int) -> dict:
    by_name = collections.defaultdict(lambda: [0, 0.0])
    for e in events:
        row = by_name[e["name"]]
        row[0] += 1
        row[1] += float(e["dur"])  # microseconds
    total = sum(v[1] for v in by_name.values()) or 1.0
    rows = sorted(by_name.items(), key=lambda kv: -kv[1][1])
    kinds = collections.defaultdict(float)
    for name, (_, dur) in by_name.items():
        kinds[kind_of(name)] += dur
    return dict(
        total_ms=total / 1e3, distinct_names=len(by_name),
        top=[dict(name=n, count=c, total_ms=d / 1e3, share=d / total) for n, (c, d) in rows[:top]],
        kinds={k: dict(total_ms=v / 1e3, share=v / total) for k, v in
               sorted(kinds.items(), key=lambda kv: -kv[1])})


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--preset", default="PointNMaze")
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--piece", default="agent_unrolled",
                    help="a component_speed.py piece (agent_unrolled, vq, rollout, ...) or chunk")
    ap.add_argument("--steps", type=int, default=50, help="updates per call (update pieces)")
    ap.add_argument("--repeats", type=int, default=3, help="traced calls")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--trace-dir", default="/tmp/cqm_profile")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    for name in ("members", "steps", "repeats", "top"):
        if getattr(args, name) < 1:
            raise ValueError(f"--{name} must be >= 1, got {getattr(args, name)}")

    import jax

    from benchmarks.component_speed import build_pieces
    from benchmarks.trainer_speed import compiled_chunk, trainers_by_members
    from cqm_jax import config

    overrides = dict(kv.split("=", 1) for kv in args.set)
    if args.piece == "chunk":
        overrides.setdefault("iters_per_chunk", "1")
    base = config.from_dict(overrides, config.load_preset(args.preset))
    (n, cfg, tr, hp), = trainers_by_members(base, [args.members])
    if args.piece == "chunk":
        compiled, state, hp, _ = compiled_chunk(tr, hp, jax.random.key(0))
        state, met = compiled(state, hp)  # first chunk: random phase, buffer fill

        def call():
            nonlocal state
            state, met = compiled(state, hp)
            return met
    else:
        fns, fn_args = build_pieces(tr, cfg, n, hp, args.steps)
        if args.piece not in fns:
            raise ValueError(f"--piece must be chunk or one of {sorted(fns)}, got {args.piece!r}")
        compiled = jax.jit(fns[args.piece]).lower(*fn_args).compile()

        def call():
            return compiled(*fn_args)
    jax.block_until_ready(call())  # warm

    os.makedirs(args.trace_dir, exist_ok=True)
    traces = lambda: set(glob.glob(os.path.join(args.trace_dir, "**", "perfetto_trace.json.gz"),
                                   recursive=True))
    before = traces()
    t = time.perf_counter()
    with jax.profiler.trace(args.trace_dir, create_perfetto_trace=True):
        for _ in range(args.repeats):
            jax.block_until_ready(call())
    wall = (time.perf_counter() - t) / args.repeats
    new = sorted(traces() - before, key=os.path.getmtime)
    if not new:
        raise RuntimeError(f"the profiler wrote no perfetto_trace.json.gz under {args.trace_dir}")
    with gzip.open(new[-1]) as f:
        events, source = device_events(json.load(f))
    summary = summarise(events, args.top)
    per_call = summary["total_ms"] / args.repeats
    print(f"{args.piece}, {n} member(s), {jax.devices()[0].device_kind}: wall {1e3 * wall:.2f} ms "
          f"per call (traced), summed {source} time {per_call:.2f} ms per call; "
          f"{summary['distinct_names']} distinct names")
    print("\n| kind | ms per call | share |\n|---|---:|---:|")
    for k, v in summary["kinds"].items():
        print(f"| {k} | {v['total_ms'] / args.repeats:.3f} | {v['share']:.1%} |")
    print("\n| name | calls per traced call | ms per call | share |\n|---|---:|---:|---:|")
    for r in summary["top"]:
        print(f"| {r['name'][:90]} | {r['count'] / args.repeats:.0f} | "
              f"{r['total_ms'] / args.repeats:.3f} | {r['share']:.1%} |")
    save_results(args.out, summary["top"], preset=args.preset, overrides=overrides,
                 piece=args.piece, members=n, steps=args.steps, repeats=args.repeats,
                 source=source, wall_ms_per_call=1e3 * wall, summed_ms_per_call=per_call,
                 kinds=summary["kinds"], trace=new[-1])


if __name__ == "__main__":
    main()
