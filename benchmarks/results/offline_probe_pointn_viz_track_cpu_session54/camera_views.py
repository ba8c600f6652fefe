"""Draw camera_views.png: PointNMaze-Viz's camera riding on the agent at height 4, tilt 60,
turning with it (row 1, ``ego``, session 53's best pose) and along the world's +y whatever
the agent's heading (row 2, ``track``), then ``track`` at height 6 looking straight down
(tilt 89, row 3); four places, each at two headings (columns in pairs), 32x32 as the probe
saw them. Run from the repo root:
python benchmarks/results/offline_probe_pointn_viz_track_cpu_session54/camera_views.py"""
import importlib.util
import os

HERE = os.path.dirname(os.path.abspath(__file__))
_spec = importlib.util.spec_from_file_location("camera_views_s53", os.path.join(
    HERE, "..", "offline_probe_pointn_viz_camera_cpu_session53", "camera_views.py"))
s53 = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(s53)

POSES = [{"camera_height": 4.0, "tilt_deg": 60.0},
         {"camera": "track", "camera_height": 4.0, "tilt_deg": 60.0},
         {"camera": "track", "camera_height": 6.0, "tilt_deg": 89.0}]
STATES = [(0, 0, 0), (0, 0, 1.57), (8, 0, 1.57), (8, 0, 3.14), (8, 8, 3.14), (8, 8, -1.57),
          (0, 8, 3.14), (0, 8, 0)]
s53.draw(POSES, STATES, os.path.join(HERE, "camera_views.png"))
