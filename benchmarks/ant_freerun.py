"""Free-running MJX against MuJoCo C for ant physics settings (CPU is enough).

    python benchmarks/ant_freerun.py --variants contacts_12,contacts_8,newton_it4_ls2,contacts_8_ls2

``tests/test_ant.py``'s ``test_short_rollout_matches_mujoco_c`` scenario (its ``free_run_qpos``:
8 UMaze states, 5 of them pushed into walls, 5 env steps of the same random actions) for each
variant of
``ant_throughput.VARIANTS``: the largest |qpos| gap after 5 env steps between MJX and MuJoCo C
with the same options, and between MJX and MuJoCo C run to convergence (100 / 50 iterations).
The test's tolerance is 0.02 against C with the same options. Session 34 used it to choose
between 8 contacts and 8 contacts with 2 line-search iterations
(``benchmarks/results/ant_throughput_h200_session34/``).
"""

from __future__ import annotations

import argparse
import os
import sys

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path[:0] = [ROOT, os.path.join(ROOT, "tests")]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--variants", default="contacts_12,contacts_8,newton_it4_ls2,contacts_8_ls2")
    ap.add_argument("--env", default="AntUMaze", choices=["AntUMaze"],
                    help="the test's wall-pushed states are placed for the UMaze")
    args = ap.parse_args()
    from benchmarks.ant_throughput import VARIANTS
    names = [v for v in args.variants.split(",") if v]
    for v in names:
        if v not in VARIANTS or v == "full_data":
            raise ValueError(f"--variants: unknown or not a physics variant: {v!r}")

    import chex
    import mujoco
    import numpy as np

    import envs_mjx
    import test_ant

    print("| variant | options | max qpos gap, C same options | max qpos gap, C converged |")
    print("|---|---|---:|---:|")
    for v in names:
        chex.clear_trace_counter()
        j = test_ant._jitted(envs_mjx.make(args.env, **VARIANTS[v]))
        same = mujoco.MjModel.from_xml_string(j.env.xml)
        conv = mujoco.MjModel.from_xml_string(j.env.xml)
        conv.opt.iterations, conv.opt.ls_iterations = 100, 50
        gaps = []
        for m in (same, conv):
            mjx_qpos, c_qpos = test_ant.free_run_qpos(j, m)
            gaps.append(float(np.abs(mjx_qpos - c_qpos).max()))
        print(f"| {v} | {VARIANTS[v]} | {gaps[0]:.5f} | {gaps[1]:.5f} |", flush=True)


if __name__ == "__main__":
    main()
