"""Free-running MJX against MuJoCo C for ant physics settings (CPU is enough).

    python benchmarks/ant_freerun.py --variants contacts_12,contacts_8,newton_it4_ls2,contacts_8_ls2

``tests/test_ant.py``'s ``test_short_rollout_matches_mujoco_c`` scenario (8 UMaze states, 5 of
them pushed into walls, 5 env steps of the same random actions) for each variant of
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

here = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.join(here, ".."), os.path.join(here, "..", "tests"), here]


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--variants", default="contacts_12,contacts_8,newton_it4_ls2,contacts_8_ls2")
    ap.add_argument("--env", default="AntUMaze", choices=["AntUMaze"],
                    help="the test's wall-pushed states are placed for the UMaze")
    args = ap.parse_args()
    from ant_throughput import VARIANTS
    names = [v for v in args.variants.split(",") if v]
    for v in names:
        if v not in VARIANTS or v == "full_data":
            raise ValueError(f"--variants: unknown or not a physics variant: {v!r}")

    import chex
    import jax
    import jax.numpy as jnp
    import mujoco
    import numpy as np

    import envs_mjx
    import test_ant as T

    print("| variant | options | max qpos gap, C same options | max qpos gap, C converged |")
    print("|---|---|---:|---:|")
    for v in names:
        chex.clear_trace_counter()
        j = T._jitted(envs_mjx.make(args.env, **VARIANTS[v]))
        same = mujoco.MjModel.from_xml_string(j.env.xml)
        conv = mujoco.MjModel.from_xml_string(j.env.xml)
        conv.opt.iterations, conv.opt.ls_iterations = 100, 50
        s0, _ = T._wall_states(j, jax.random.PRNGKey(2))
        gaps = []
        for m in (same, conv):
            datas = [mujoco.MjData(m) for _ in range(T.B)]
            for b, d in enumerate(datas):
                T._set_c(d, np.asarray(s0.qpos[b]), np.asarray(s0.qvel[b]))
            rng, s = np.random.default_rng(2), s0
            for _ in range(5):
                a = rng.uniform(-1, 1, (T.B, 8)).astype(np.float32)
                for b, d in enumerate(datas):
                    T._c_step(j, m, d, a[b])
                s = j.step(s, jnp.asarray(a))
            gaps.append(float(np.abs(np.asarray(s.qpos) - np.stack([d.qpos for d in datas])).max()))
        print(f"| {v} | {VARIANTS[v]} | {gaps[0]:.5f} | {gaps[1]:.5f} |", flush=True)


if __name__ == "__main__":
    main()
