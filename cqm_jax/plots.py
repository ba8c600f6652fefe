"""Plots of a run: learning curves and the maze with its landmark graph (like paper Fig. 5)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from envs_mjx import maze as maze_lib  # noqa: E402


def save_png(fig, path: str, dpi: int = 110) -> None:
    """``fig`` as a 256-colour palette PNG (median cut, no dithering): about a third of the
    bytes of matplotlib's RGBA PNG for these line and scatter plots, mean error under one
    level of 255. Why: every file in the repository travels with each GPU call, under a
    64 MiB limit the figures of benchmarks/results were filling (19 MB in session 38)."""
    import io

    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    buf.seek(0)
    with Image.open(buf) as im:
        data = palette_png_bytes(im)
    with open(path, "wb") as f:
        f.write(data)


def palette_png_bytes(im) -> bytes:
    """A PIL image as the bytes of a 256-colour palette PNG (median cut, no dithering,
    optimised); a palette image keeps its palette."""
    import io

    from PIL import Image

    if im.mode != "P":
        im = im.convert("RGB").quantize(256, method=Image.Quantize.MEDIANCUT,
                                        dither=Image.Dither.NONE)
    buf = io.BytesIO()
    im.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def plot_curves(rows: list[dict], labels: list[str], path: str) -> None:
    """Success, curriculum-goal distance, alpha, graph size and (rows that have it) the share
    of evaluation episodes whose final goal the graph plan reaches, against env steps, one
    line per member."""
    if not rows:
        return
    steps = np.array([r["env_steps"] for r in rows])
    panels = [("success_any", "success rate (final goal)"),
              ("curriculum_goal_distance", "curriculum goal to final goal (x-y)"),
              ("alpha", "alpha (Eq. 6)"), ("graph_nodes", "graph nodes")]
    if all("eval_goal_reachable" in r for r in rows):  # runs before session 17 lack it
        panels.append(("eval_goal_reachable", "final goal reachable on the graph"))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.3))
    for ax, (key, title) in zip(axes, panels):
        vals = np.array([r[key] for r in rows], dtype=float)  # (n_rows, n_members)
        for i, lab in enumerate(labels):
            ax.plot(steps, vals[:, i], lw=1.2, label=lab)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("env steps per member")
        ax.grid(alpha=0.3)
    if len(labels) <= 8:
        axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, path, 110)
    plt.close(fig)


def draw_maze(ax, spec: maze_lib.MazeSpec) -> None:
    for cx, cy, hx, hy in maze_lib.wall_boxes(spec):
        ax.add_patch(Rectangle((cx - hx, cy - hy), 2 * hx, 2 * hy, color="0.35", lw=0))
    x0, x1, y0, y1 = spec.extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")


def plot_graph(spec, nodes_xy, node_mask, edge_dist, goals_xy, goal_is_final, final_goals_xy,
               path: str, title: str = "") -> None:
    """The maze, graph nodes and edges, recent curriculum goals and the final goal(s)."""
    fig, ax = plt.subplots(figsize=(5, 5 * (spec.extent[3] - spec.extent[2])
                                    / max(spec.extent[1] - spec.extent[0], 1e-6) + 0.4))
    draw_maze(ax, spec)
    nodes_xy, node_mask = np.asarray(nodes_xy), np.asarray(node_mask, bool)
    edges = np.isfinite(np.asarray(edge_dist)) & node_mask[:, None] & node_mask[None]
    for i, j in zip(*np.nonzero(edges)):
        ax.plot(nodes_xy[[i, j], 0], nodes_xy[[i, j], 1], color="tab:blue", lw=0.4, alpha=0.35)
    ax.scatter(nodes_xy[node_mask, 0], nodes_xy[node_mask, 1], s=10, c="tab:blue",
               label=f"landmarks ({node_mask.sum()})", zorder=3)
    goals_xy, goal_is_final = np.asarray(goals_xy), np.asarray(goal_is_final, bool)
    cur = ~goal_is_final
    if cur.any():
        ax.scatter(goals_xy[cur, 0], goals_xy[cur, 1], s=22, marker="x", c="tab:orange",
                   label="curriculum goals", zorder=4)
    f = np.asarray(final_goals_xy)
    ax.scatter(f[:, 0], f[:, 1], s=120, marker="*", c="tab:red", label="final goal", zorder=5)
    ax.scatter([0], [0], s=40, marker="o", c="k", label="start", zorder=5)
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    save_png(fig, path, 110)
    plt.close(fig)


def plot_curriculum_images(goal_images, goal_is_final, start_image, waypoint_images,
                           waypoint_xy, path: str, title: str = "", max_goals: int = 16) -> None:
    """Image envs (paper Fig. 6 right): the last curriculum goals as images (final goals
    marked), and one planned route from a start image through its waypoint images to the
    goal (the last entry), each captioned with the x-y of the state it shows."""
    goal_images = np.asarray(goal_images)[:max_goals]
    goal_is_final = np.asarray(goal_is_final, bool)[:max_goals]
    waypoint_images, waypoint_xy = np.asarray(waypoint_images), np.asarray(waypoint_xy)
    n_cols = max(len(goal_images), len(waypoint_images) + 1, 1)
    n_cols = min(n_cols, 16)
    rows_g = -(-len(goal_images) // n_cols)
    rows_w = -(-(len(waypoint_images) + 1) // n_cols)
    n_rows = rows_g + rows_w
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(max(1.2 * n_cols, 5.0), 1.45 * n_rows + 0.5),
                             squeeze=False)
    for ax in axes.flat:
        ax.axis("off")
    for k, (img, fin) in enumerate(zip(goal_images, goal_is_final)):
        ax = axes[k // n_cols, k % n_cols]
        ax.imshow(img, interpolation="nearest")
        ax.set_title("final" if fin else f"goal {k}", fontsize=7, color="tab:red" if fin else "k")
    seq = [np.asarray(start_image)] + list(waypoint_images)
    for k, img in enumerate(seq):
        ax = axes[rows_g + k // n_cols, k % n_cols]
        ax.imshow(img, interpolation="nearest")
        if k == 0:
            cap = "start"
        else:
            x, y = waypoint_xy[k - 1]
            cap = f"{'goal' if k == len(seq) - 1 else k} ({x:.1f}, {y:.1f})"
        ax.set_title(cap, fontsize=7)
    fig.suptitle(f"{title}\ncurriculum goals (top); a planned route to the final goal "
                 "(bottom)", fontsize=8)
    fig.tight_layout()
    save_png(fig, path, 110)
    plt.close(fig)
