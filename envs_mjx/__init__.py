"""Maze environments for CQM in JAX/MJX: ``make(name)``, ``list_envs()``, ``make_maze_env(grid)``.

Every env has pure ``reset(key, goal=None)`` and ``step(state, action)`` and knows its success
test (``goal_reached``/``reward`` on observations). This package never imports ``cqm_jax``.
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

from envs_mjx import _cpu_linalg
from envs_mjx.maze import MazeSpec, parse_grid, wall_boxes, wall_segments  # noqa: F401

# jax < 0.11 on the CPU: MJX's batched Cholesky and triangular solves can deadlock there (see
# the module); mend it before anything is traced.
_cpu_linalg.apply()

# Maps of SPEC section 1 (rows top to bottom).
N_MAZE = ["BBBBB", "BR..B", "BBB.B", "BG..B", "BBBBB"]
SPIRAL_MAZE = ["BBBBB", "BR..B", "BBB.B", "B...B", "B.BBB", "B..GB", "BBBBB"]
THREE_WAY_MAZE = ["BBBBBBBBBB", "B...B..G.B", "B.B.B.BBBB", "BR..B..GBB", "BBB.B.BBBB",
                  "B.B...BG.B", "B...B....B", "BBBBBBBBBB"]
TWO_WAY_MAZE = ["BBBBBBB", "BBG...B", "B.BRB.B", "B...GBB", "BBBBBBB"]

MAPS = {"PointNMaze": N_MAZE, "PointSpiralMaze": SPIRAL_MAZE, "Point3WayMaze": THREE_WAY_MAZE,
        "AntUMaze": N_MAZE, "Ant2WayMaze": TWO_WAY_MAZE}

_REGISTRY: dict[str, Callable[..., Any]] = {}


def register(name: str, factory: Callable[..., Any]) -> None:
    """Register ``factory(**overrides) -> env`` under ``name``."""
    _REGISTRY[name] = factory


def list_envs() -> list[str]:
    """Names accepted by :func:`make`, sorted."""
    return sorted(_REGISTRY)


def make(name: str, **overrides):
    """Build a registered env; keyword overrides go to its constructor (e.g. ``horizon=100``)."""
    if name not in _REGISTRY:
        raise ValueError(f"env: unknown name {name!r}; known envs: {', '.join(list_envs())}")
    return _REGISTRY[name](**overrides)


def make_maze_env(grid: Sequence[str], agent: str = "point", **kwargs):
    """An env on a user's own grid (list of strings over ``B . R G``, rows top to bottom).

    ``agent`` is ``"point"`` or ``"ant"``; other keyword arguments go to the agent's env class
    (``horizon``, ``goal_radius``, ...). A malformed grid raises ``ValueError`` saying where.
    """
    if agent == "point":
        from envs_mjx.point import PointMazeEnv
        return PointMazeEnv(grid, **{"name": "PointCustomMaze", **kwargs})
    if agent == "ant":
        from envs_mjx.ant import AntMazeEnv
        return AntMazeEnv(grid, **{"name": "AntCustomMaze", **kwargs})
    raise ValueError(f"agent: must be 'point' or 'ant', got {agent!r}")


def _point(name, grid, horizon, **fixed):
    def factory(**overrides):
        from envs_mjx.point import PointMazeEnv
        kw = {"name": name, "horizon": horizon, "goal_radius": 0.5, **fixed, **overrides}
        return PointMazeEnv(grid, **kw)
    return factory


register("PointNMaze", _point("PointNMaze", N_MAZE, 150))
register("PointSpiralMaze", _point("PointSpiralMaze", SPIRAL_MAZE, 250))
register("Point3WayMaze", _point("Point3WayMaze", THREE_WAY_MAZE, 200))

# importing these registers the ant and vision envs (an import error must surface, not hide them)
from envs_mjx import ant as _ant  # noqa: E402,F401
from envs_mjx import vision as _vision  # noqa: E402,F401
