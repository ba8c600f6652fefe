"""Is a still ant upright? Torso height, uprightness and speed of a run's buffered episodes.

    python benchmarks/ant_posture.py RUN_DIR

Restores the run's latest checkpoint (as ``inspect_run.py`` does) and, per member, over the
episodes of the random phase and the last 64 episodes written, prints the median torso height
``qpos[2]``, the median up-component of the torso's z axis (``1 - 2 (qx^2 + qy^2)`` from the
quaternion ``qpos[3:7]``; 1 upright, < 0 on its back), the share of episodes that end with it
below 0.3 (fallen over), the median x-y speed ``|qvel[0:2]|``, and of the stored actions
(exploration included) the mean ``|a|`` and the share within 0.1 of the bounds (+-1): a still
ant with small actions applies no torque, one with large ones braces. Ant envs only.
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run_dir")
    args = ap.parse_args(argv)

    from cqm_jax.train import load_run_config, open_run, restore_run_state

    env_name = load_run_config(args.run_dir)[0].env
    if not env_name.startswith("Ant"):
        ap.error(f"ant envs only, the run is {env_name}")
    cfg, labels, _, _, trainer = open_run(args.run_dir)
    state, _ = restore_run_state(args.run_dir, trainer)
    buf = state.members.buffer
    obs, act, insert, size = (np.asarray(v) for v in (buf.obs, buf.actions, buf.insert_pos,
                                                       buf.size))
    n_ep = obs.shape[1]
    n_random = min(trainer.sizes["random_iters"] * cfg.num_envs, n_ep)
    print(f"{'member':>28} {'episodes':>8} {'z':>5} {'up':>5} {'fallen':>6} {'|v_xy|':>6} "
          f"{'|a|':>5} {'|a|>0.9':>7}")
    for i, label in enumerate(labels):
        recent = (insert[i] - 1 - np.arange(min(64, int(size[i])))) % n_ep
        for name, slots in (("random", np.arange(n_random)), ("recent", recent)):
            o = obs[i, slots]
            up = 1.0 - 2.0 * (o[..., 4] ** 2 + o[..., 5] ** 2)
            speed = np.linalg.norm(o[..., 15:17], axis=-1)
            a = np.abs(act[i, slots])
            print(f"{label:>28} {name:>8} {np.median(o[..., 2]):5.2f} {np.median(up):5.2f} "
                  f"{np.mean(up[:, -1] < 0.3):6.2f} {np.median(speed):6.2f} {a.mean():5.2f} "
                  f"{np.mean(a > 0.9):7.2f}")


if __name__ == "__main__":
    main()
