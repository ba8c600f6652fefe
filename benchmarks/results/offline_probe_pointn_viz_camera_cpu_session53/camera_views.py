"""Draw camera_views.png: PointNMaze-Viz's ego camera at three poses (rows: the env's own,
tilt 0, height 4 with tilt 60), at 8 states along the maze (x, y, heading), 32x32 as the probe
saw them. Run from the repo root: python benchmarks/results/offline_probe_pointn_viz_camera_cpu_session53/camera_views.py"""
import os

import jax.numpy as jnp
import numpy as np
from PIL import Image

import envs_mjx

POSES = [{}, {"tilt_deg": 0.0}, {"camera_height": 4.0, "tilt_deg": 60.0}]
STATES = [(0, 0, 0), (4, 0, 0), (8, 0, 1.57), (8, 4, 1.57), (8, 8, 3.14), (4, 8, 3.14),
          (0, 8, 3.14), (0, 8, 0)]
S = 32


def draw(poses, states, path, size=S):
    """One row per pose (PointNMaze-Viz env keywords), one column per state (x, y, heading)."""
    rows = []
    for pose in poses:
        env = envs_mjx.make("PointNMaze-Viz", physics=False, image_size=size, **pose)
        ims = [np.asarray(env.render_state(jnp.array([x, y, t, 0.0, 0.0, 0.0])))
               .reshape(size, size, 3) for x, y, t in states]
        rows.append(np.concatenate(ims, 1))
    img = Image.fromarray(np.concatenate(rows, 0)).resize(
        (len(states) * 4 * size, len(poses) * 4 * size), Image.NEAREST)
    img.quantize(64).save(path, optimize=True)


if __name__ == "__main__":
    draw(POSES, STATES, os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                     "camera_views.png"))
