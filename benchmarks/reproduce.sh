#!/usr/bin/env bash
# One learning result per call: train a preset with N vmapped seeds under a wall-clock limit,
# inspect the final landmark graphs, and copy the small outputs (at most 8 files) to OUT.
#
#   bash benchmarks/reproduce.sh PRESET [SEEDS] [TIME_LIMIT_S] [OUT] [extra train flags...]
#   bash benchmarks/reproduce.sh PointSpiralMaze 4 500 "$OUT"
#   bash benchmarks/reproduce.sh AntUMaze 4 500 "$OUT" --curriculum false     # one ablation
#   bash benchmarks/reproduce.sh PointSpiralMaze 4 490 "$OUT" --ablations
#       # one program, 20 members: full/seed0..3 and no_curriculum, no_graph, no_planning,
#       # no_goal_convergence x 4 seeds (the switches are traced; paper Fig. 9)
#
# The commit in log.txt comes from benchmarks/COMMIT where a `git archive` filled it in
# (export-subst; the device calls extract one over the copied tree), else from git (session
# 19: the device copy's .git read 9cac006 while the tree ran was 8db58a8, so the archive wins).
# The run directory (checkpoints, TensorBoard) stays in /tmp; OUT gets log.txt (this script's
# output, with the card), metrics.jsonl, config.json, summary.json, curves.png (-Viz presets:
# curriculum_goals.png), diag.json, diag.png, curves_redrawn.png: 8 files, the device tool's
# limit, so add nothing to OUT.
# Time: TIME_LIMIT_S is train's --time-limit (compile included; no chunk starts that would end
# past it). After training, the inspection and the plots took 70 s on an H100 (session 6, 4
# members; 69 s on an H200, session 34), so a 10-minute device call fits TIME_LIMIT_S <= 500
# (less for 20 members, and ~60 s less for Point3WayMaze / Ant2WayMaze, whose goal-by-goal
# evaluation follows).
# Compilation cache across calls (nothing else survives between them): CACHE_IN=DIR extracts
# every DIR/*.tar into the cache before training (a tar from another card or other programs
# only misses: the keys hold the device kind and the program); CACHE_OUT=1 packs the cache
# into OUT/xla_cache_<card>.tar in curves_redrawn.png's place (OUT stays at 8 files;
# plot_results.py redraws the curves from metrics.jsonl anywhere). A -Viz compile is 126-137 s
# of a 420-s limit (H200 s41, H100 s38).
# Continuing a run past one call's limit: RESUME=1 keeps /tmp/cqm_run_PRESET and resumes it
# (`train --resume`; the extra flags may then only be --env-steps N, more than it was given),
# which works on a machine still warm from the call before: its /tmp survives (session 49).
#   RESUME=1 bash benchmarks/reproduce.sh PointSpiralMaze-Viz-explore 1 420 "$OUT" --env-steps 200000
# A call's own cap: CALL_S=N (seconds from this script's start; give the call's timeout less
# what runs before the script, e.g. the pip install) runs the inspection and the goal-by-goal
# evaluation under `timeout` with what is left of N less 20 s, and skips them (saying so) when
# less than 60 s would be left, so the lines after them (the cache tar, the redrawn curves)
# still run: session 52's seed-1 call trained to its 560-s limit and the 600-s cap cut its
# inspection, and with it everything after.
set -euo pipefail
preset=${1:?preset}; seeds=${2:-4}; limit=${3:-500}; out=${4:-results_$preset}; shift $(( $# < 4 ? $# : 4 ))
here=$(cd "$(dirname "$0")/.." && pwd)
run=/tmp/cqm_run_$preset
if [ -n "${RESUME:-}" ]; then
  if [ ! -f "$run/config.json" ]; then
    echo "RESUME: $run holds no run (a fresh machine? its /tmp is gone)" >&2; exit 2
  fi
else
  rm -rf "$run"
fi
mkdir -p "$out"
# everything this script prints also goes to OUT/log.txt as it happens (a call cut by its
# limit still returns it), headed by the card and the commit, so no caller adds files to OUT
exec > >(tee -a "$out/log.txt") 2>&1
cd "$here"
echo "reproduce.sh $preset seeds=$seeds limit=$limit${RESUME:+ RESUME} extra: $* | $(date -u +%FT%TZ)"
gpu=$(nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | head -1 || true)
echo "card: $gpu" \
  "| jax $(python3 -c 'import jax; print(jax.__version__, jax.devices()[0].device_kind)' 2>/dev/null | tail -1)" \
  "| commit $(grep -v '^\$Format' benchmarks/COMMIT 2>/dev/null || git rev-parse --short HEAD 2>/dev/null || echo '?')"
export CQM_COMPILE_CACHE=${CQM_COMPILE_CACHE:-/tmp/cqm_xla_cache}
if [ "$CQM_COMPILE_CACHE" = off ] && [ -n "${CACHE_IN:-}${CACHE_OUT:-}" ]; then
  echo "CACHE_IN / CACHE_OUT need a compilation cache, and CQM_COMPILE_CACHE is off" >&2; exit 2
fi
[ "$CQM_COMPILE_CACHE" = off ] || mkdir -p "$CQM_COMPILE_CACHE"
if [ -n "${CACHE_IN:-}" ]; then
  for t in "$CACHE_IN"/*.tar; do [ -f "$t" ] && tar -xf "$t" -C "$CQM_COMPILE_CACHE"; done
  echo "compile cache $CQM_COMPILE_CACHE: $(find "$CQM_COMPILE_CACHE" -type f | wc -l) files" \
    "($(du -sh "$CQM_COMPILE_CACHE" | cut -f1)) from $CACHE_IN"
fi
rc=0
if [ -n "${RESUME:-}" ]; then  # the run's config.json fixes preset and seeds
  set -- --resume "$run" "$@"
else
  set -- --preset "$preset" --seeds "$seeds" --run-dir "$run" "$@"
fi
python3 -m cqm_jax.train "$@" --time-limit "$limit" --no-progress 2>&1 \
  | grep --line-buffered -v "import warp\|import mujoco_warp" || rc=$?
# the learning results reach OUT before the inspection (which compiles for about a minute on a
# GPU), so a call cut during it still returns them
# image presets: the trainer's curriculum_goals.png (paper Fig. 6, right) takes curves.png's
# place (curves_redrawn.png draws the same curves from metrics.jsonl), so OUT stays at 8 files
# (by the run's env, not the preset's name: a variant such as PointSpiralMaze-Viz-explore)
env=$(python3 -c "import json, sys; print(json.load(open(sys.argv[1]))['config']['env'])" \
      "$run/config.json" 2>/dev/null || echo "$preset")
case "$env" in
  *-Viz) figs=curriculum_goals.png ;;
  *) figs=curves.png ;;
esac
for f in metrics.jsonl config.json summary.json $figs; do
  [ -f "$run/$f" ] && cp "$run/$f" "$out/"
done
if [ "$rc" != 0 ]; then echo "training exited with $rc; what it wrote is in $out" >&2; exit "$rc"; fi
# what is left of CALL_S for one more step, less a 20-s reserve ("" without CALL_S: no limit)
left() { [ -z "${CALL_S:-}" ] && return 0; echo $(( CALL_S - SECONDS - 20 )); }
# run "$@" under what is left, or say it is skipped (under 60 s left)
in_time() {
  local what=$1 t; shift; t=$(left)
  if [ -z "$t" ]; then "$@"; return; fi
  if [ "$t" -lt 60 ]; then echo "CALL_S=$CALL_S: $what skipped, ${t} s left" >&2; return 0; fi
  timeout "$t" "$@" || echo "CALL_S=$CALL_S: $what ended or was cut ($?) at ${t} s" >&2
}
in_time "the inspection" python3 benchmarks/inspect_run.py "$run" --out "$run" 2>&1 \
  | grep --line-buffered -v "import warp\|import mujoco_warp"
for f in diag.json diag.png; do
  [ -f "$run/$f" ] && cp "$run/$f" "$out/"
done
# the n-way mazes: success goal by goal (the trainer's evaluation mixes the goals), printed
# into log.txt only (OUT holds 8 files already); about a minute more on a GPU
case "$env" in
  *3Way*|*2Way*) in_time "the goal-by-goal evaluation" \
                   python3 benchmarks/eval_goals.py "$run" --episodes 32 2>&1 \
                   | grep --line-buffered -v "import warp\|import mujoco_warp" || true ;;
esac
if [ -n "${CACHE_OUT:-}" ]; then
  card=$(grep -o 'H[0-9]\+' <<< "$gpu" | head -1 || true); card=${card:-cpu}
  tar -cf "/tmp/xla_cache_$card.tar" -C "$CQM_COMPILE_CACHE" .
  size=$(stat -c %s "/tmp/xla_cache_$card.tar")
  echo "compile cache: $(find "$CQM_COMPILE_CACHE" -type f | wc -l) files, $size bytes"
  if [ "$size" -le 16000000 ]; then cp "/tmp/xla_cache_$card.tar" "$out/"
  else echo "compile cache over the 16-MB file limit: not returned"; fi
else
  python3 benchmarks/plot_results.py "$out" --out "$out/curves_redrawn.png" || true
fi
