"""Draw camera_views.png: PointNMaze-Viz's camera riding on the agent at height 4, tilt 60,
turning with it (row 1, ``ego``, session 53's best pose) and along the world's +y whatever
the agent's heading (row 2, ``track``), then ``track`` at height 6 looking straight down
(tilt 89, row 3); four places, each at two headings (columns in pairs), 32x32 as the probe
saw them. Run from the repo root:
python benchmarks/results/offline_probe_pointn_viz_track_cpu_session54/camera_views.py"""
import os

import jax.numpy as jnp
import numpy as np
from PIL import Image

import envs_mjx

POSES = [{"camera_height": 4.0, "tilt_deg": 60.0},
         {"camera": "track", "camera_height": 4.0, "tilt_deg": 60.0},
         {"camera": "track", "camera_height": 6.0, "tilt_deg": 89.0}]
STATES = [(0, 0, 0), (0, 0, 1.57), (8, 0, 1.57), (8, 0, 3.14), (8, 8, 3.14), (8, 8, -1.57),
          (0, 8, 3.14), (0, 8, 0)]
S = 32
rows = []
for pose in POSES:
    env = envs_mjx.make("PointNMaze-Viz", physics=False, image_size=S, **pose)
    ims = [np.asarray(env.render_state(jnp.array([x, y, t, 0.0, 0.0, 0.0]))).reshape(S, S, 3)
           for x, y, t in STATES]
    rows.append(np.concatenate(ims, 1))
img = Image.fromarray(np.concatenate(rows, 0)).resize((8 * 4 * S, len(POSES) * 4 * S),
                                                      Image.NEAREST)
img.quantize(64).save(os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                   "camera_views.png"), optimize=True)
