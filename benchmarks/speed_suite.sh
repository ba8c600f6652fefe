#!/usr/bin/env bash
# One device call (~9 min on an H100/H200) that measures the trainer's speed knobs side by side:
#   1. component timings (benchmarks/component_speed.py), 1 and 4 members: with the critics
#      fused, every piece (agent update as cond / unrolled schedule, VQ update, rollout,
#      rebuild); unfused, the agent update alone;
#   2. the whole trainer (benchmarks/trainer_speed.py) at 1 and 4 members with the defaults.
#
#   bash benchmarks/speed_suite.sh OUT [PRESET]
#
# Writes OUT/comp_fused.json, OUT/comp_unfused.json, OUT/trainer_speed.json (3 files); each
# step has its own timeout so that one slow compile cannot eat the call.
set -uo pipefail
out=${1:?out dir}; preset=${2:-PointNMaze}
here=$(cd "$(dirname "$0")/.." && pwd)
cd "$here"; mkdir -p "$out"
quiet() { grep -v "import warp\|import mujoco_warp"; }
# fused (the GPU default): every piece; unfused: the agent update alone (what fusing changes)
timeout 240 python3 benchmarks/component_speed.py --preset "$preset" --members 1,4 --repeats 3 \
  --pieces agent_cond,agent_unrolled,vq,rollout,rebuild --set fuse_critics=on --label fused \
  --out "$out/comp_fused.json" 2>&1 | quiet
timeout 120 python3 benchmarks/component_speed.py --preset "$preset" --members 1,4 --repeats 3 \
  --pieces agent_cond,agent_unrolled --set fuse_critics=off --label unfused \
  --out "$out/comp_unfused.json" 2>&1 | quiet
timeout 200 python3 benchmarks/trainer_speed.py --preset "$preset" --seeds 1,4 --chunks 1 \
  --iters-per-chunk 2 --out "$out/trainer_speed.json" 2>&1 | quiet
