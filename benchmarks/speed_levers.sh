#!/usr/bin/env bash
# The levers on the trainer's wall time that need no learning run, each step with its own
# timeout so one slow compile cannot eat the call.
#   default  members DEFAULT_SEEDS (1,16) with the defaults: the cost of 16 vmapped seeds against
#            one, same machine (issue goal: at most 2x);
#   bf16     16 members with `matmul_precision: bf16` (bf16 inputs, f32 accumulation);
#   tf32     16 members with `matmul_precision: tf32` (TF32 tensor cores), both against the
#            default 16-member row (session 6, H100: -2 % and +3 %; JAX's default already runs
#            float32 matmuls on TF32 tensor cores there);
#   bf16act  16 members with `activation_dtype: bfloat16` (the hidden layers' activations in
#            bfloat16: the 16-member program is bound by memory bandwidth, session 6);
#   noautotune  1 member with XLA's GPU autotuning off (`--xla_gpu_autotune_level=0`): how much
#            of the compile time is autotuning, and what it costs to run.
#   notriton 16 members with XLA's Triton GEMM fusions off (`--xla_gpu_enable_triton_gemm=false`:
#            every matmul goes to cuBLAS; session 6's profile found the top GEMM fusion at ~30
#            TFLOP/s, a small share of the card's TF32 peak);
#   utd      members DEFAULT_SEEDS with the update-ratio knob (`updates_per_step 0.25`,
#            `batch_size 4096`, `tau 0.02`: the CPU's candidate, session 14), against `default`.
#
#   bash benchmarks/speed_levers.sh OUT [PRESET]
#   LEVERS="default tf32" DEFAULT_SEEDS=16 bash benchmarks/speed_levers.sh OUT   # one 10-min call
#
# Measured on an H100 (session 6): a 1-member PointNMaze chunk compiles in 77 s, and a 16-member
# step (compile, warm-up chunk, timed chunk) takes about 100 s, so all five levers do not fit
# one 10-minute call: split them with LEVERS. STEP_TIMEOUT (s, default 250) bounds each step;
# ITERS (default 1) is the iterations per timed chunk.
#
# Writes OUT/levers_{default,bf16,tf32,bf16act,noautotune,notriton,utd}.json and prints one table at the end.
set -uo pipefail
out=${1:?out dir}; preset=${2:-PointNMaze}
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"; mkdir -p "$out"
quiet() { grep -v "import warp\|import mujoco_warp"; }
all_levers="default bf16act bf16 tf32 noautotune notriton utd"  # also the table's row order
levers=${LEVERS:-$all_levers}; t=${STEP_TIMEOUT:-250}
for lever in $levers; do  # refuse a typo before any device time is spent
  if [[ " $all_levers " != *" $lever "* ]]; then
    echo "unknown lever '$lever' (LEVERS: $all_levers)" >&2; exit 2
  fi
done
speed=(python3 benchmarks/trainer_speed.py --preset "$preset" --chunks 1 --iters-per-chunk "${ITERS:-1}")
for lever in $levers; do
  case $lever in
    default) timeout "$t" "${speed[@]}" --seeds "${DEFAULT_SEEDS:-1,16}" --out "$out/levers_default.json" 2>&1 | quiet ;;
    bf16|tf32) timeout "$t" "${speed[@]}" --seeds 16 --set matmul_precision=$lever --out "$out/levers_$lever.json" 2>&1 | quiet ;;
    bf16act) timeout "$t" "${speed[@]}" --seeds 16 --set activation_dtype=bfloat16 --out "$out/levers_bf16act.json" 2>&1 | quiet ;;
    noautotune) XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_autotune_level=0" timeout "$t" \
        "${speed[@]}" --seeds 1 --out "$out/levers_noautotune.json" 2>&1 | quiet ;;
    notriton) XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_enable_triton_gemm=false" timeout "$t" \
        "${speed[@]}" --seeds 16 --out "$out/levers_notriton.json" 2>&1 | quiet ;;
    utd) timeout "$t" "${speed[@]}" --seeds "${DEFAULT_SEEDS:-1,16}" --set updates_per_step=0.25 \
        --set batch_size=4096 --set tau=0.02 --out "$out/levers_utd.json" 2>&1 | quiet ;;
  esac
done
python3 - "$out" $all_levers <<'PY'
import json, os, sys
out = sys.argv[1]
print("\n| setting | members | compile s | env steps/s total | updates/s per member |")
print("|---|---:|---:|---:|---:|")
for name in sys.argv[2:]:
    path = os.path.join(out, f"levers_{name}.json")
    if not os.path.exists(path):
        print(f"| {name} | (no result) | | | |")
        continue
    for r in json.load(open(path))["rows"]:
        print(f"| {name} | {r['members']} | {r['compile_s']:.1f} | {r['env_steps_per_s_total']:,.0f} "
              f"| {r['updates_per_s_member']:,.0f} |")
PY
