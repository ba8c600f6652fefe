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


_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?(?P<name>[\w.\-]+) = (?P<rest>.*)$")
_OPCODE = re.compile(r"(?:^|[\s}\)])(?P<op>[a-z][\w\-]*)\(")
_TABLE_ROW = re.compile(r"^(\d+) (.*)$")


def kernel_key(name: str) -> str:
    """An HLO instruction name as XLA:GPU names its kernel (``gemm_fusion_dot.261`` ->
    ``gemm_fusion_dot_261``)."""
    return re.sub(r"[.\-]", "_", name)


def _frame_tables(text: str) -> dict:
    """The optimized HLO text's FileNames / FunctionNames / FileLocations / StackFrames tables
    (XLA prints them before the computations), as dicts of id -> row."""
    tables, current = {}, None
    for line in text.splitlines():
        if line in ("FileNames", "FunctionNames", "FileLocations", "StackFrames"):
            current = tables.setdefault(line, {})
            continue
        if current is None:
            continue
        m = _TABLE_ROW.match(line)
        if not m:
            current = None if not line.strip() else current
            continue
        body = m.group(2)
        if body.startswith("{"):
            current[int(m.group(1))] = dict(re.findall(r"(\w+)=(\d+)", body))
        else:
            current[int(m.group(1))] = body.strip('"')
    return tables


def _source_of(frame_id: int, tables: dict, prefer: str) -> str:
    """``file:line (function)`` of the innermost three stack frames whose file contains
    ``prefer``, innermost first (else the innermost frame); "" when the tables lack the frame."""
    frames, locs = tables.get("StackFrames", {}), tables.get("FileLocations", {})
    files, funcs = tables.get("FileNames", {}), tables.get("FunctionNames", {})
    chain, seen = [], set()
    while frame_id in frames and frame_id not in seen:
        seen.add(frame_id)
        loc = locs.get(int(frames[frame_id].get("file_location_id", -1)))
        if loc:
            path = files.get(int(loc.get("file_name_id", -1)), "?")
            path = path[path.rindex(prefer):] if prefer and prefer in path else path
            chain.append("%s:%s (%s)" % (path,
                                        loc.get("line", "?"),
                                        funcs.get(int(loc.get("function_name_id", -1)), "?")))
        # XLA prints a frame's parent as its id + 1 (0 + 1 for a root frame): f -> g -> h
        # prints h's frame 4 with parent_frame_id=4 for g's frame 3, and <module>'s frame 1
        # with parent_frame_id=1 (tests/test_profile_trace.py checks this on a compiled program)
        frame_id = int(frames[frame_id].get("parent_frame_id", 1)) - 1
    ours = [c for c in chain if prefer and prefer in c]
    return " <- ".join(ours[:3]) if ours else (chain[0] if chain else "")


def hlo_index(text: str, prefer: str = "cqm_jax") -> dict:
    """What each instruction of an optimized HLO module (``compiled.as_text()``) is, keyed by
    its kernel name (``kernel_key``): opcode, result shape, the jax op_name of its metadata and
    its source (the innermost three frames in files whose path contains ``prefer``, from XLA's
    stack-frame tables, or the older source_file/source_line metadata). A fusion also lists the
    distinct op_names inside the computation it calls (up to 4)."""
    tables = _frame_tables(text)
    comp_ops, index, comp = {}, {}, None
    for line in text.splitlines():
        head = re.match(r"^(?:ENTRY\s+)?%?([\w.\-]+) \(.*\{\s*$", line)
        if head and "=" not in line.split("(")[0]:
            comp = head.group(1)
            continue
        m = _INSTR.match(line)
        if not m:
            continue
        rest = m.group("rest")
        op = _OPCODE.search(rest)
        if not op:
            continue
        meta = re.search(r'op_name="([^"]*)"', rest)
        op_name = meta.group(1) if meta else ""
        if comp is not None and op_name:
            names = comp_ops.setdefault(comp, [])
            if op_name not in names:
                names.append(op_name)
        frame = re.search(r"stack_frame_id=(\d+)", rest)
        old = re.search(r'source_file="([^"]*)" source_line=(\d+)', rest)
        source = (_source_of(int(frame.group(1)), tables, prefer) if frame else
                  f"{old.group(1)}:{old.group(2)}" if old else "")
        calls = re.search(r"calls=%?([\w.\-]+)", rest)
        index[kernel_key(m.group("name"))] = dict(
            opcode=op.group("op"), shape=rest[:op.start("op")].strip(), op_name=op_name,
            source=source, calls=calls.group(1) if calls else "")
    for row in index.values():
        row["inner_ops"] = comp_ops.get(row.pop("calls"), [])[:4]
    return index


def summarise(events: list[dict], top: int, index: dict | None = None) -> dict:
    """Device time by event name (the ``top`` names), by kind, and, with an ``hlo_index``, by
    source line of the program. Each event is looked up by its own ``hlo_op`` argument where the
    trace gives one (a cuBLAS kernel name is shared by many gemm custom-calls, and XLA launches
    identical fusions under one kernel name), else by its kernel name; a top row's ``hlo`` is
    the instruction that took most of its time."""
    by_name = collections.defaultdict(lambda: [0, 0.0])
    by_name_op = collections.defaultdict(lambda: collections.defaultdict(float))
    by_source = collections.defaultdict(float)
    for e in events:
        dur = float(e["dur"])  # microseconds
        row = by_name[e["name"]]
        row[0] += 1
        row[1] += dur
        if index is None:
            continue
        op = (e.get("args") or {}).get("hlo_op") or ""
        key = kernel_key(op) if op and kernel_key(op) in index else kernel_key(e["name"])
        w = index.get(key)
        if w:
            by_name_op[e["name"]][key] += dur
        by_source[(w["source"] or w["op_name"] or "(no source in the HLO metadata)") if w else
                  "(not in the HLO: library kernel or runtime)"] += dur
    total = sum(v[1] for v in by_name.values()) or 1.0
    rows = sorted(by_name.items(), key=lambda kv: -kv[1][1])
    kinds = collections.defaultdict(float)
    for name, (_, dur) in by_name.items():
        kinds[kind_of(name)] += dur
    top_rows = []
    for n, (c, d) in rows[:top]:
        r = dict(name=n, count=c, total_ms=d / 1e3, share=d / total)
        ops = by_name_op.get(n)
        if ops:
            main_op = max(ops, key=ops.get)
            r["hlo"] = dict(index[main_op], instruction=main_op, instructions=len(ops),
                            share_of_row=ops[main_op] / d if d else 0.0)
        top_rows.append(r)
    return dict(
        total_ms=total / 1e3, distinct_names=len(by_name), top=top_rows,
        kinds={k: dict(total_ms=v / 1e3, share=v / total) for k, v in
               sorted(kinds.items(), key=lambda kv: -kv[1])},
        by_source=[dict(source=k, total_ms=v / 1e3, share=v / total) for k, v in
                   sorted(by_source.items(), key=lambda kv: -kv[1])][:top] if index else [])


def traced_events(call, repeats: int, trace_dir: str) -> tuple[list[dict], str, float, str]:
    """Run ``call()`` (already compiled and warm) ``repeats`` times under the JAX profiler;
    returns the trace's device events (``device_events``), which process they came from, the
    wall seconds per call (traced) and the Perfetto file's path."""
    import jax

    os.makedirs(trace_dir, exist_ok=True)
    traces = lambda: set(glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"),
                                   recursive=True))
    before = traces()
    t = time.perf_counter()
    with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
        for _ in range(repeats):
            jax.block_until_ready(call())
    wall = (time.perf_counter() - t) / repeats
    new = sorted(traces() - before, key=os.path.getmtime)
    if not new:
        raise RuntimeError(f"the profiler wrote no perfetto_trace.json.gz under {trace_dir}")
    with gzip.open(new[-1]) as f:
        events, source = device_events(json.load(f))
    return events, source, wall, new[-1]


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
    index = hlo_index(compiled.as_text())

    events, source, wall, trace_path = traced_events(call, args.repeats, args.trace_dir)
    summary = summarise(events, args.top, index)
    per_call = summary["total_ms"] / args.repeats
    print(f"{args.piece}, {n} member(s), {jax.devices()[0].device_kind}: wall {1e3 * wall:.2f} ms "
          f"per call (traced), summed {source} time {per_call:.2f} ms per call; "
          f"{summary['distinct_names']} distinct names")
    print("\n| kind | ms per call | share |\n|---|---:|---:|")
    for k, v in summary["kinds"].items():
        print(f"| {k} | {v['total_ms'] / args.repeats:.3f} | {v['share']:.1%} |")
    print("\n| name | calls per traced call | ms per call | share | HLO shape, op, source |"
          "\n|---|---:|---:|---:|---|")
    for r in summary["top"]:
        h = r.get("hlo")
        where = f"{h['shape'][:40]} {h['op_name'].rsplit('/', 1)[-1]} {h['source']}" if h else ""
        print(f"| {r['name'][:60]} | {r['count'] / args.repeats:.0f} | "
              f"{r['total_ms'] / args.repeats:.3f} | {r['share']:.1%} | {where} |")
    print("\n| source (innermost frames in cqm_jax) | ms per call | share |\n|---|---:|---:|")
    for r in summary["by_source"]:
        print(f"| {r['source'][:150]} | {r['total_ms'] / args.repeats:.3f} | {r['share']:.1%} |")
    save_results(args.out, summary["top"], preset=args.preset, overrides=overrides,
                 piece=args.piece, members=n, steps=args.steps, repeats=args.repeats,
                 source=source, wall_ms_per_call=1e3 * wall, summed_ms_per_call=per_call,
                 kinds=summary["kinds"], by_source=summary["by_source"], trace=trace_path)


if __name__ == "__main__":
    main()
