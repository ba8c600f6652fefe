#!/usr/bin/env bash
# One device call (~9 min on an H100/H200): the levers on the trainer's wall time that need no
# learning run, each step with its own timeout so one slow compile cannot eat the call.
#   1. members 1 and 16, defaults: the cost of 16 vmapped seeds against one, same machine
#      (issue goal: at most 2x);
#   2. members 16 with `matmul_precision: bf16` (bf16 inputs, f32 accumulation) and `tf32`
#      (TF32 tensor cores) against 1.'s 16-member row (JAX's default: at 16 seeds a bare TD3
#      update ran at about the float32 non-tensor-core peak, ../shared/STACK.md);
#   3. members 1 with XLA's GPU autotuning off (`--xla_gpu_autotune_level=0`): how much of the
#      compile time (87-90 s for 4 PointNMaze members) is autotuning, and what it costs to run.
#
#   bash benchmarks/speed_levers.sh OUT [PRESET]
#
# Writes OUT/levers_{default,bf16,tf32,noautotune}.json and prints
# one table at the end.
set -uo pipefail
out=${1:?out dir}; preset=${2:-PointNMaze}
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"; mkdir -p "$out"
quiet() { grep -v "import warp\|import mujoco_warp"; }
speed=(python3 benchmarks/trainer_speed.py --preset "$preset" --chunks 1 --iters-per-chunk 2)
timeout 220 "${speed[@]}" --seeds 1,16 --out "$out/levers_default.json" 2>&1 | quiet
for p in bf16 tf32; do
  timeout 110 "${speed[@]}" --seeds 16 --set matmul_precision=$p --out "$out/levers_$p.json" 2>&1 | quiet
done
XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0" timeout 90 \
  "${speed[@]}" --seeds 1 --out "$out/levers_noautotune.json" 2>&1 | quiet
python3 - "$out" <<'PY'
import json, os, sys
out = sys.argv[1]
print("\n| setting | members | compile s | env steps/s total | updates/s per member |")
print("|---|---:|---:|---:|---:|")
for name in ("default", "bf16", "tf32", "noautotune"):
    path = os.path.join(out, f"levers_{name}.json")
    if not os.path.exists(path):
        print(f"| {name} | (no result) | | | |")
        continue
    for r in json.load(open(path))["rows"]:
        print(f"| {name} | {r['members']} | {r['compile_s']:.1f} | {r['env_steps_per_s_total']:,.0f} "
              f"| {r['updates_per_s_member']:,.0f} |")
PY
