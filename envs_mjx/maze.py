"""Mazes from character grids: validation, geometry and the MJCF model.

A grid is a list of equal-length strings, rows top to bottom, over the alphabet
``B`` (wall), ``.`` (free), ``R`` (start, exactly one) and ``G`` (a final-goal cell, at least
one). Cell (row i, column j) has its centre at ``x = (j - j_R) * scale``,
``y = (i - i_R) * scale``: the start is the origin and rows grow in +y (SPEC section 1).

Everything outside the grid counts as wall, so a user grid without a border of ``B`` is still
closed (ours: the anchors assume a bordered map).

One builder serves every agent: :func:`parse_grid` validates and returns a :class:`MazeSpec`;
:func:`wall_segments` gives the fixed-shape segment array of the point agent's wall rule;
:func:`wall_boxes` gives one axis-aligned box per wall cell (renderer, tests);
:func:`maze_mjcf` writes the MuJoCo XML with one box geom per wall cell, loadable by MuJoCo
and MJX (so it can be rendered and ray-cast).
"""

from __future__ import annotations

import collections
import dataclasses
from typing import Sequence

import numpy as np

WALL, FREE, START, GOAL = "B", ".", "R", "G"
ALPHABET = frozenset((WALL, FREE, START, GOAL))

# Contact bits shared by every maze model. The floor collides with everything; walls have their
# own bit so that an agent chooses whether its geoms touch walls (the ant's do, the point's do
# not: its walls are the kinematic rule of point.py).
FLOOR_BITS = dict(contype=1, conaffinity=1)
WALL_BITS = dict(contype=2, conaffinity=2)


@dataclasses.dataclass(frozen=True)
class MazeSpec:
    """A validated maze. Coordinates are world x-y with the start cell at the origin."""

    grid: tuple[str, ...]
    scale: float
    start_cell: tuple[int, int]  # (row, col)
    goal_cells: tuple[tuple[int, int], ...]  # in row-major order of the grid

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.grid), len(self.grid[0])

    @property
    def free(self) -> np.ndarray:
        """(rows, cols) bool: True for cells an agent may occupy."""
        return np.array([[c != WALL for c in row] for row in self.grid], dtype=bool)

    def cell_center(self, i: int, j: int) -> tuple[float, float]:
        i0, j0 = self.start_cell
        return float((j - j0) * self.scale), float((i - i0) * self.scale)

    def cell_of(self, x, y, xp=np):
        """(row, col) of the cell containing world point(s) (x, y); may fall outside the grid.
        ``xp`` is the array module (``jax.numpy`` inside traced code)."""
        i0, j0 = self.start_cell
        col = xp.floor(xp.asarray(x) / self.scale + 0.5).astype(int) + j0
        row = xp.floor(xp.asarray(y) / self.scale + 0.5).astype(int) + i0
        return row, col

    def is_wall_at(self, x, y, xp=np):
        """True where world point(s) lie inside a wall cell (outside the grid counts as wall);
        ``xp`` as in :meth:`cell_of`."""
        row, col = self.cell_of(x, y, xp)
        rows, cols = self.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        free = xp.asarray(self.free)[xp.clip(row, 0, rows - 1), xp.clip(col, 0, cols - 1)]
        return ~(inside & free)

    @property
    def goals_xy(self) -> np.ndarray:
        """(n_goals, 2) float32 goal cell centres."""
        return np.array([self.cell_center(i, j) for i, j in self.goal_cells], dtype=np.float32)

    @property
    def size_xy(self) -> tuple[float, float]:
        """Interior size (width, height) spanned by the free cells' bounding box plus its walls'
        inner faces, as the paper's Appendix C counts it: ``(cols - 2) * scale`` by
        ``(rows - 2) * scale`` for a bordered map."""
        rows, cols = self.shape
        return float((cols - 2) * self.scale), float((rows - 2) * self.scale)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """World (xmin, xmax, ymin, ymax) of the whole grid, walls included."""
        rows, cols = self.shape
        x0, y0 = self.cell_center(0, 0)
        x1, y1 = self.cell_center(rows - 1, cols - 1)
        h = self.scale / 2
        return x0 - h, x1 + h, y0 - h, y1 + h

    def wall_cells(self, border: bool = True) -> list[tuple[int, int]]:
        """Wall cells in row-major order; with ``border`` also the implicit ring outside the grid
        next to a free cell on the grid's edge."""
        rows, cols = self.shape
        cells = [(i, j) for i in range(rows) for j in range(cols) if self.grid[i][j] == WALL]
        if border:
            free = self.free
            ring = set()
            for i in range(rows):
                for j in range(cols):
                    if free[i, j] and (i in (0, rows - 1) or j in (0, cols - 1)):
                        for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                            a, b = i + di, j + dj
                            if not (0 <= a < rows and 0 <= b < cols):
                                ring.add((a, b))
            cells += sorted(ring)
        return cells


def parse_grid(grid: Sequence[str], scale: float = 4.0) -> MazeSpec:
    """Validate a character grid and return its :class:`MazeSpec`.

    Raises ``ValueError`` saying what is wrong and where: an empty grid, ragged rows, an unknown
    character, no or several ``R``, no ``G``, or a ``G`` that cannot be reached from ``R``
    through free cells (4-connected).
    """
    if isinstance(grid, str):
        raise ValueError("grid: expected a list of strings (rows top to bottom), got one string")
    grid = tuple(grid)
    if not grid or not all(isinstance(r, str) for r in grid):
        raise ValueError(f"grid: expected a non-empty list of strings, got {grid!r}")
    if not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"scale: must be a positive number, got {scale!r}")
    width = len(grid[0])
    if width == 0:
        raise ValueError("grid: row 0 is empty")
    for i, row in enumerate(grid):
        if len(row) != width:
            raise ValueError(
                f"grid: ragged rows: row {i} has {len(row)} characters, row 0 has {width}")
        for j, c in enumerate(row):
            if c not in ALPHABET:
                raise ValueError(
                    f"grid: unknown character {c!r} at row {i}, column {j} "
                    f"(allowed: 'B' wall, '.' free, 'R' start, 'G' goal)")
    starts = [(i, j) for i, row in enumerate(grid) for j, c in enumerate(row) if c == START]
    if not starts:
        raise ValueError("grid: no start cell 'R'")
    if len(starts) > 1:
        raise ValueError(f"grid: {len(starts)} start cells 'R' at (row, column) {starts}; "
                         "exactly one is allowed")
    goals = tuple((i, j) for i, row in enumerate(grid) for j, c in enumerate(row) if c == GOAL)
    if not goals:
        raise ValueError("grid: no goal cell 'G'")
    reached = _reachable(grid, starts[0])
    for i, j in goals:
        if not reached[i][j]:
            raise ValueError(f"grid: goal 'G' at row {i}, column {j} is walled off: no path of "
                             f"free cells leads to it from the start 'R' at row {starts[0][0]}, "
                             f"column {starts[0][1]}")
    return MazeSpec(grid=grid, scale=float(scale), start_cell=starts[0], goal_cells=goals)


def _bfs_parents(grid: Sequence[str], start: tuple[int, int]) -> dict:
    """Breadth-first search over free cells, 4-connected: {reached cell: its parent}."""
    rows, cols = len(grid), len(grid[0])
    parent = {start: None}
    queue = collections.deque([start])
    while queue:
        i, j = queue.popleft()
        for a, b in ((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1)):
            if 0 <= a < rows and 0 <= b < cols and (a, b) not in parent and grid[a][b] != WALL:
                parent[(a, b)] = (i, j)
                queue.append((a, b))
    return parent


def _reachable(grid: Sequence[str], start: tuple[int, int]) -> list[list[bool]]:
    parent = _bfs_parents(grid, start)
    return [[(i, j) in parent for j in range(len(grid[0]))] for i in range(len(grid))]


def reachable_cells(spec: MazeSpec) -> np.ndarray:
    """(rows, cols) bool: free cells reachable from the start."""
    return np.array(_reachable(spec.grid, spec.start_cell), dtype=bool)


def shortest_cell_path(spec: MazeSpec, goal_cell: tuple[int, int] | None = None):
    """The cells of a shortest 4-connected path from the start cell to ``goal_cell`` (default:
    the first goal cell), both ends included: ``[(row, col), ...]``. Consecutive cell centres
    are ``scale`` apart, so the k-th cell lies ``k * scale`` along the path."""
    goal = tuple(goal_cell) if goal_cell is not None else spec.goal_cells[0]
    parent = _bfs_parents(spec.grid, spec.start_cell)
    if goal not in parent:
        raise ValueError(f"goal_cell: {goal} is not reachable from the start {spec.start_cell}")
    path = [goal]
    while parent[path[-1]] is not None:
        path.append(parent[path[-1]])
    return path[::-1]


def wall_segments(spec: MazeSpec, radius: float = 0.4) -> np.ndarray:
    """Segments of the point agent's wall rule, ``(S, 4)`` float32 rows ``x1, y1, x2, y2``.

    Every face of a wall cell that borders a free cell becomes a segment at distance
    ``scale/2 + radius`` from the cell's centre, spanning the face widened by ``radius`` at both
    ends (SPEC section 1). Cells outside the grid are walls.
    """
    rows, cols = spec.shape
    free = spec.free
    h = spec.scale / 2
    segs = []
    for i, j in spec.wall_cells(border=True):
        cx, cy = spec.cell_center(i, j)
        # neighbour (di, dj) -> the face's outward normal in world x-y: +row is +y
        for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            a, b = i + di, j + dj
            if not (0 <= a < rows and 0 <= b < cols and free[a, b]):
                continue
            nx, ny = dj, di
            d, w = h + radius, h + radius
            px, py = cx + nx * d, cy + ny * d  # face centre, pushed out by the radius
            tx, ty = -ny, nx  # along the face
            segs.append((px - tx * w, py - ty * w, px + tx * w, py + ty * w))
    return np.asarray(segs, dtype=np.float32).reshape(-1, 4)


def wall_boxes(spec: MazeSpec) -> np.ndarray:
    """``(n_walls, 4)`` float32 rows ``cx, cy, half_x, half_y``, one per wall cell (incl. ring)."""
    h = spec.scale / 2
    return np.asarray([(*spec.cell_center(i, j), h, h) for i, j in spec.wall_cells(border=True)],
                      dtype=np.float32).reshape(-1, 4)


def _attrs(d: dict) -> str:
    return " ".join(f'{k}="{v}"' for k, v in d.items())


def maze_mjcf(spec: MazeSpec, agent_body: str, *, option: str = "", default: str = "",
              actuator: str = "", extra_worldbody: str = "", wall_height: float = 2.0,
              wall_rgba=None, model_name: str = "maze", asset: str = "") -> str:
    """The MuJoCo XML of a maze: a floor plane, one box per wall cell, and the agent's body.

    Each wall is a box of half-size ``scale/2 x scale/2`` and height ``wall_height`` (its top at
    z = wall_height), named ``wall_<row>_<col>`` (ring cells outside the grid get negative or
    out-of-range indices). ``wall_rgba(i, j) -> (r, g, b, a)`` colours walls individually (used
    by the vision envs so places can be told apart); default is a uniform grey.
    """
    h = spec.scale / 2
    x0, x1, y0, y1 = spec.extent
    fx, fy = (x1 - x0) / 2 + h, (y1 - y0) / 2 + h
    walls = []
    for i, j in spec.wall_cells(border=True):
        cx, cy = spec.cell_center(i, j)
        rgba = wall_rgba(i, j) if wall_rgba is not None else (0.55, 0.55, 0.6, 1.0)
        walls.append(
            f'<geom name="wall_{i}_{j}" type="box" pos="{cx} {cy} {wall_height / 2}" '
            f'size="{h} {h} {wall_height / 2}" rgba="{" ".join(map(str, rgba))}" '
            f'{_attrs(WALL_BITS)}/>')
    return f"""<mujoco model="{model_name}">
  <compiler angle="degree" coordinate="local" inertiafromgeom="true"/>
  {option}
  {default}
  <asset>{asset}</asset>
  <worldbody>
    <light directional="true" pos="0 0 30" dir="0 0 -1" diffuse="0.8 0.8 0.8"/>
    <geom name="floor" type="plane" pos="{(x0 + x1) / 2} {(y0 + y1) / 2} 0" size="{fx} {fy} 1"
          rgba="0.85 0.85 0.8 1" friction="1 0.5 0.5" {_attrs(FLOOR_BITS)}/>
    {chr(10).join('    ' + w for w in walls)}
    {agent_body}
    {extra_worldbody}
  </worldbody>
  {actuator}
</mujoco>
"""


def free_space_geodesic(spec: MazeSpec, a, b, radius: float = 0.4, chunk: int = 256) -> np.ndarray:
    """Shortest x-y path lengths from points ``a`` to points ``b`` (each ``(n, 2)`` or ``(2,)``)
    through the free space of an agent centre that keeps ``radius`` from every wall: the
    complement of the wall cells' boxes grown by ``radius > 0`` (the point's wall rule, whose
    segments lie ``scale/2 + radius`` from a wall cell's centre; for the ant a lower bound, its
    body is wider). Exact for that polygonal domain: a shortest path bends only at the grown
    boxes' corners, so it is the visibility graph over those corners (Floyd-Warshall over them,
    then each pair's best entry and exit corners, or the straight segment where nothing blocks
    it). NumPy, float64; for analysis, not for the trainer. Pass agent positions: a point inside
    a grown box (never a position of the point, whose wall rule keeps it out) gets inf or a
    distance that means nothing.

    The point agent moves at most 1 per env step (``|a0| <= 1``, plus the reset velocities'
    drift), so ``free_space_geodesic(x_t, x_{t+k}) <= k`` (about) along any of its trajectories,
    and reaching a goal disc of radius ``r`` from ``x`` takes at least ``geodesic - r`` steps.
    """
    if not (np.isfinite(radius) and radius > 0):
        # at 0 neighbouring boxes only touch, and the open boxes' seams would let paths through
        raise ValueError(f"radius: must be positive, got {radius!r}")
    a = np.atleast_2d(np.asarray(a, np.float64))
    b = np.atleast_2d(np.asarray(b, np.float64))
    if a.shape != b.shape or a.shape[-1] != 2:
        raise ValueError(f"a, b: expected two (n, 2) arrays of x-y, got {a.shape} and {b.shape}")
    boxes = wall_boxes(spec).astype(np.float64)
    lo, hi = boxes[:, :2] - boxes[:, 2:] - radius, boxes[:, :2] + boxes[:, 2:] + radius
    eps = 1e-7 * max(1.0, spec.scale)
    corners = np.concatenate([np.stack([lo[:, 0], lo[:, 1]], 1), np.stack([lo[:, 0], hi[:, 1]], 1),
                              np.stack([hi[:, 0], lo[:, 1]], 1), np.stack([hi[:, 0], hi[:, 1]], 1)])
    inside = np.any(np.all((corners[:, None] > lo[None] + eps) & (corners[:, None] < hi[None] - eps),
                           axis=-1), axis=1)
    # the bends lie in free cells; a grown corner in a wall cell is inside that cell's box
    verts = np.unique(corners[~inside & ~spec.is_wall_at(corners[:, 0], corners[:, 1])], axis=0)
    lo_s, hi_s = lo + eps, hi - eps  # open boxes: a path may run along a face or touch a corner

    def clear(p, q):
        """(..., 2) segments p -> q: True where no grown box's interior is crossed."""
        d = (q - p)[..., None, :]
        pp = p[..., None, :]
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo_s - pp) / d, (hi_s - pp) / d
        flat = d == 0
        within = (pp > lo_s) & (pp < hi_s)
        near = np.where(flat, np.where(within, -np.inf, np.inf), np.minimum(t1, t2))
        far = np.where(flat, np.where(within, np.inf, -np.inf), np.maximum(t1, t2))
        enter = np.maximum(np.maximum(near[..., 0], near[..., 1]), 0.0)
        leave = np.minimum(np.minimum(far[..., 0], far[..., 1]), 1.0)
        return ~np.any(enter < leave, axis=-1)

    n_v = verts.shape[0]
    vv = np.linalg.norm(verts[:, None] - verts[None], axis=-1)
    graph = np.where(clear(np.broadcast_to(verts[:, None], (n_v, n_v, 2)),
                           np.broadcast_to(verts[None], (n_v, n_v, 2))), vv, np.inf)
    np.fill_diagonal(graph, 0.0)
    for k in range(n_v):
        graph = np.minimum(graph, graph[:, k, None] + graph[None, k, :])
    out = np.empty(a.shape[0])
    for s in range(0, a.shape[0], chunk):
        pa, pb = a[s:s + chunk], b[s:s + chunk]
        m = pa.shape[0]
        to_v = lambda p: np.where(clear(np.broadcast_to(p[:, None], (m, n_v, 2)),
                                        np.broadcast_to(verts[None], (m, n_v, 2))),
                                  np.linalg.norm(p[:, None] - verts[None], axis=-1), np.inf)
        da, db = to_v(pa), to_v(pb)
        via = np.min(da + np.min(graph[None] + db[:, None, :], axis=2), axis=1) \
            if n_v else np.full(m, np.inf)
        direct = np.where(clear(pa, pb), np.linalg.norm(pa - pb, axis=-1), np.inf)
        out[s:s + chunk] = np.minimum(direct, via)
    return out
