"""How far can this ant walk in one episode? Open-loop gaits searched in MuJoCo C.

    python benchmarks/ant_gait.py [--trials 150] [--climb 300] [--out FILE.json]

A check on the physics, not on the learner: if the env's ant (``envs_mjx.make_maze_env`` with
the AntUMaze options, here on an open 9 x 9-cell floor so that no wall is in reach) could not
move far in an episode whatever it did, no agent could reach AntUMaze's final goal, which lies
~24 along the U from the start in a 350-step episode. The gait is a sinusoid per actuator,
``ctrl_j(t) = clip(offset_j + amp_j * sin(2 pi f t + phase_j), -1, 1)`` with one frequency
``f``, stepped by MuJoCo C on the env's own XML (``env.xml``, ``env.frame_skip`` physics steps
per env step) from the standing pose without reset noise. ``--trials`` random gaits, then
``--climb`` steps of a (1 + 1) hill climb from the best on the final x-y displacement. The
uniform random actions of the random phase are the comparison. Prints a table; ``--out``
writes it as JSON.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

OPEN_FLOOR = (["BBBBBBBBBBB"] + ["B.........B"] * 4 + ["B....R....B"] + ["B.........B"] * 3
              + ["B........GB", "BBBBBBBBBBB"])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=150, help="random open-loop gaits")
    ap.add_argument("--climb", type=int, default=300, help="hill-climb steps from the best")
    ap.add_argument("--random-episodes", type=int, default=10, help="uniform-random episodes")
    ap.add_argument("--horizon", type=int, default=350, help="env steps per episode (AntUMaze)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="JSON file for the results")
    args = ap.parse_args(argv)
    for field in ("trials", "horizon", "random_episodes"):
        if getattr(args, field) < 1:
            ap.error(f"--{field.replace('_', '-')}: must be >= 1, got {getattr(args, field)}")
    if args.climb < 0:
        ap.error(f"--climb: must be >= 0, got {args.climb}")

    import mujoco  # noqa: PLC0415

    import envs_mjx  # noqa: PLC0415

    env = envs_mjx.make_maze_env(OPEN_FLOOR, agent="ant", horizon=args.horizon)
    m = mujoco.MjModel.from_xml_string(env.xml)
    d = mujoco.MjData(m)
    dt = m.opt.timestep * env.frame_skip  # seconds per env step

    def episode(ctrl_of_t):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = env.qpos0
        x0 = d.qpos[:2].copy()
        farthest = 0.0
        for t in range(args.horizon):
            d.ctrl[:] = ctrl_of_t(t)
            mujoco.mj_step(m, d, nstep=env.frame_skip)
            farthest = max(farthest, float(np.linalg.norm(d.qpos[:2] - x0)))
        return float(np.linalg.norm(d.qpos[:2] - x0)), farthest, float(d.qpos[2])

    def gait(p):
        f, amp, phase, off = p
        return episode(lambda t: np.clip(off + amp * np.sin(2 * np.pi * f * t * dt + phase), -1, 1))

    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    trials = []
    for _ in range(args.trials):
        p = (rng.uniform(0.3, 3.0), rng.uniform(0.2, 1.0, 8), rng.uniform(0, 2 * np.pi, 8),
             rng.uniform(-0.5, 0.5, 8))
        trials.append((gait(p), p))
    trials.sort(key=lambda r: -r[0][0])
    displacements = np.array([r[0][0] for r in trials])
    best_res, best = trials[0]
    for _ in range(args.climb):
        f, amp, phase, off = best
        q = (float(np.clip(f * np.exp(rng.normal(0, 0.1)), 0.2, 4.0)),
             np.clip(amp + rng.normal(0, 0.1, 8), 0, 1), phase + rng.normal(0, 0.3, 8),
             np.clip(off + rng.normal(0, 0.1, 8), -1, 1))
        res = gait(q)
        if res[0] > best_res[0]:
            best_res, best = res, q
    random_final = []
    for k in range(args.random_episodes):
        r = np.random.default_rng(args.seed + 1000 + k)
        random_final.append(episode(lambda t, r=r: r.uniform(-1, 1, 8))[0])
    elapsed = time.perf_counter() - start

    out = {
        "horizon": args.horizon, "seconds_per_env_step": dt, "trials": args.trials,
        "climb": args.climb, "seed": args.seed,
        "random_gaits_displacement": {"best": float(displacements[0]),
                                      "p90": float(np.quantile(displacements, 0.9)),
                                      "median": float(np.median(displacements))},
        "climbed_gait": {"displacement": best_res[0], "farthest": best_res[1],
                         "final_torso_z": best_res[2], "frequency_hz": float(best[0]),
                         "amplitude": np.asarray(best[1]).round(3).tolist(),
                         "phase": np.mod(best[2], 2 * np.pi).round(3).tolist(),
                         "offset": np.asarray(best[3]).round(3).tolist()},
        "uniform_random_displacement_mean": float(np.mean(random_final)),
        "elapsed_s": elapsed,
    }
    ep_s = args.horizon * dt
    print(f"| policy ({args.horizon} env steps = {ep_s:.1f} s) | final x-y displacement |")
    print("|---|---:|")
    print(f"| uniform random actions, mean of {args.random_episodes} | "
          f"{out['uniform_random_displacement_mean']:.2f} |")
    print(f"| {args.trials} random open-loop gaits: median / 90th percentile / best | "
          f"{np.median(displacements):.2f} / {np.quantile(displacements, 0.9):.2f} / "
          f"{displacements[0]:.2f} |")
    print(f"| best gait hill-climbed {args.climb} steps ({best[0]:.2f} Hz) | "
          f"{best_res[0]:.2f} (torso z {best_res[2]:.2f} at the end) |")
    print(f"({elapsed:.0f} s)")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
