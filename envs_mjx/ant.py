"""The ant in a maze on MJX physics: AntUMaze, Ant2WayMaze and any user grid (SPEC section 1).

The agent is the efficient-HRL ant (a sphere torso and four two-segment legs, 8 hinge motors,
gear 30, ctrl in [-1, 1], armature 1, damping 1, timestep 0.01, 5 physics steps per env step, torso
at z 0.75). Observation ``qpos[:15] ++ qvel[:14]`` (29-d); goals are observations.

Walls. The maze builder writes one static box per wall cell (for rendering and ray casting); the
ant does not collide with those. It collides with ``N_LOCAL_WALLS = 3`` mocap boxes of the same
size that are moved, before every physics step, onto the wall cells of the 2 x 2 block of cells
nearest the torso (the torso's own cell is free; free cells of the block get a box parked far
below the floor). No point of the ant lies farther than ``ANT_REACH = 1.21`` from the torso
centre, and every point within ``scale / 2 = 2`` of the torso lies inside that block, so the ant
meets exactly the walls it would meet in the full model, at 3 boxes instead of one per wall
cell (18 in AntUMaze, 24 in Ant2WayMaze). ``reference_xml(full_walls=True)`` is the brute-force
model (every wall cell collides) that the tests compare against with MuJoCo's C stepping.

Physics and speed choices (measured on this repo's CPU; ``benchmarks/results/ant_tuning.md``
has the tables and ``benchmarks/ant_throughput.py --variants ...`` times each on a GPU):
- Local walls (above): MuJoCo C on the env's XML and on the brute-force XML agree to 5e-9 in
  qpos over 10,000 kicked env steps per maze; the ant's wall pairs drop from 13 x 18 (24) to 39.
- Ant vs walls through explicit ``<pair>`` with margin 0 and the original contact parameters:
  MJX's box colliders ignore margin, so with the original 0.02 MJX and C would start the contact
  at different distances (ours: the ant stops at the face, not 0.02 before it). All 13 ant geoms
  touch the floor through contype bits, as in the original; none touches another ant geom.
- ``cone="elliptic"``: with the original pyramidal cone MJX and C differ by 1.5 in qvel after
  one env step, because MJX's plane-capsule contact frame differs from C's for steep legs and a
  pyramid is not symmetric about the normal; the elliptic cone is, and the two agree.
- Newton, ``iterations=4``, ``ls_iterations=4``: one env step of ants kicked into walls stays
  within 2.7e-4 (qpos) and 0.011 (qvel) of MuJoCo C run to convergence (100 / 50 iterations),
  the same as with 2 or 8 line-search iterations; 3 Newton iterations give 0.21, 2 give 0.74,
  CG (4) 2.3, CG (8) 0.58. 2 line-search iterations (1.03x more on an H200 with 8 contacts)
  are not taken: over 5 free-running env steps MJX then parts from MuJoCo C with the same
  options by 0.024 in qpos (0.0016 at 4), which ``tests/test_ant.py`` refuses, though both
  settings stand 0.024 from C run to convergence (``benchmarks/ant_freerun.py``). In
  float64, MJX and C with the same options agree to 3e-7 (qpos) and 2e-5 (qvel): what is left
  is numerics (float32, 4 iterations instead of 100), not a different model.
- ``max_contact_points=8`` of the 100 candidate contacts (25 floor, 75 walls) reach the solver;
  kicked random rollouts in MuJoCo C never had more than 7 active at once (100,000 physics steps
  per maze); 8, 12, 24 and uncapped give the same result. On an H100 at batch 32,768, 12
  contacts stepped 469k env steps/s against 304k with 24
  (``benchmarks/results/ant_variants_h100.md``);
  on an H200, 8 contacts stepped 663k against 541k with 12, the default to session 33
  (``benchmarks/results/ant_throughput_h200_session34/``; the fidelity check of both,
  ``benchmarks/results/ant_variants_cpu_session33/``; ``tests/test_ant.py``'s free-running
  check reads 8 and 12 the same to the last digit).
- Euler integrator, MuJoCo's default, with implicit joint damping (ours: SPEC names none; the
  efficient-HRL XML's RK4 costs four full forward passes, collisions included, per physics step).
- The state kept between env steps is ``qpos, qvel, qacc_warmstart`` (424 bytes per env with
  obs and goal) rather than the whole ``mjx.Data`` (21,300 bytes); every env step starts from a
  constant ``mjx.Data``, which MuJoCo's step recomputes from them, ``ctrl`` and the mocap boxes.

A diverged simulation (non-finite or ``|value| > diverge_limit``, or torso z outside
``z_range``) ends the episode: ``done = 1``, ``info["diverged"] = 1`` and the returned state is
the previous one (sanitised), so nothing non-finite reaches a buffer.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from envs_mjx import maze as maze_lib
from envs_mjx.task import XYGoalTask

GEAR = 30.0
TORSO_Z = 0.75
RESET_POS_NOISE = 0.1
RESET_VEL_NOISE = 0.1
N_LOCAL_WALLS = 3
ANT_REACH = 1.21  # farthest geom point from the torso centre: 0.2*sqrt(2)*2 + 0.4*sqrt(2) + 0.08
PARK_Z = -50.0  # where unused local wall boxes wait (far from anything)

# (name, leg direction, ankle axis, ankle range) in the body order of the efficient-HRL ant.
_LEGS = (("front_left", (1, 1), "-1 1 0", "30 70"), ("front_right", (-1, 1), "1 1 0", "-70 -30"),
         ("back", (-1, -1), "-1 1 0", "-70 -30"), ("right_back", (1, -1), "1 1 0", "30 70"))
_ACTUATED = ("hip_4", "ankle_4", "hip_1", "ankle_1", "hip_2", "ankle_2", "hip_3", "ankle_3")
_SOLVERS = {"newton": "Newton", "cg": "CG"}
_INTEGRATORS = {"euler": "Euler", "rk4": "RK4", "implicitfast": "implicitfast"}
_CONES = {"pyramidal": "pyramidal", "elliptic": "elliptic"}
# Contact parameters of the original geom defaults, repeated on the explicit wall pairs (pairs do
# not inherit them from the geoms).
_CONTACT = 'condim="3" friction="1 1 0.5 0.5 0.5" solref="0.02 1" solimp="0.8 0.8 0.01"'


def ant_body() -> str:
    """The efficient-HRL ant's body tree (13 geoms: torso sphere, 12 capsules)."""
    legs = []
    for k, (name, (dx, dy), axis, rng) in enumerate(_LEGS, start=1):
        a, b = 0.2 * dx, 0.2 * dy
        legs.append(f"""<body name="{name}_leg" pos="0 0 0">
        <geom name="aux_{k}_geom" type="capsule" size="0.08" fromto="0 0 0 {a} {b} 0"/>
        <body name="aux_{k}" pos="{a} {b} 0">
          <joint name="hip_{k}" type="hinge" pos="0 0 0" axis="0 0 1" range="-30 30"/>
          <geom name="leg_{k}_geom" type="capsule" size="0.08" fromto="0 0 0 {a} {b} 0"/>
          <body name="foot_{k}" pos="{a} {b} 0">
            <joint name="ankle_{k}" type="hinge" pos="0 0 0" axis="{axis}" range="{rng}"/>
            <geom name="ankle_{k}_geom" type="capsule" size="0.08"
                  fromto="0 0 0 {2 * a} {2 * b} 0"/>
          </body>
        </body>
      </body>""")
    return f"""<body name="torso" pos="0 0 {TORSO_Z}">
      <geom name="torso_geom" type="sphere" size="0.25" pos="0 0 0"/>
      <joint name="root" type="free" limited="false" pos="0 0 0" armature="0" damping="0"/>
      {chr(10).join(legs)}
    </body>"""


_ANT_GEOMS = ("torso_geom",) + tuple(f"{p}_{k}_geom" for k in range(1, 5)
                                     for p in ("aux", "leg", "ankle"))

# Every ant geom touches the floor (contype 1 meets the floor's conaffinity 1) and no other ant
# geom (conaffinity 0); walls (bits 2) and the local boxes (bits 0) only through <pair>.
_DEFAULT = """<default>
    <joint limited="true" armature="1" damping="1"/>
    <geom condim="3" contype="1" conaffinity="0" margin="0.01" friction="1 0.5 0.5"
          solref="0.02 1" solimp="0.8 0.8 0.01" density="5.0" rgba="0.8 0.6 0.4 1"/>
  </default>"""


def _local_wall_bodies(spec: maze_lib.MazeSpec) -> str:
    h = spec.scale / 2
    return "\n".join(
        f'<body name="local_wall_{k}" mocap="true" pos="0 0 {PARK_Z}">'
        f'<geom name="local_wall_{k}" type="box" size="{h} {h} 1" contype="0" conaffinity="0" '
        f'group="4" rgba="0 0 0 0"/></body>' for k in range(N_LOCAL_WALLS))


def ant_maze_xml(spec: maze_lib.MazeSpec, *, full_walls: bool = False, solver: str = "newton",
                 iterations: int = 4, ls_iterations: int = 4, integrator: str = "euler",
                 cone: str = "elliptic", max_contact_points: int = 8, wall_rgba=None) -> str:
    """The MJCF of the ant in ``spec``'s maze.

    With ``full_walls=False`` (the env's model) the ant collides with the ``N_LOCAL_WALLS`` mocap
    boxes; with ``full_walls=True`` (a reference for MuJoCo C) with every wall cell instead and
    without a contact cap.
    """
    if full_walls:
        walls = [f"wall_{i}_{j}" for i, j in spec.wall_cells(border=True)]
    else:
        walls = [f"local_wall_{k}" for k in range(N_LOCAL_WALLS)]
    pairs = "\n    ".join(f'<pair geom1="{g}" geom2="{w}" margin="0" {_CONTACT}/>'
                          for w in walls for g in _ANT_GEOMS)
    motors = "\n    ".join(f'<motor joint="{j}" gear="{GEAR}" ctrlrange="-1 1" ctrllimited="true"/>'
                           for j in _ACTUATED)
    custom = "" if full_walls or max_contact_points is None else (
        f'<custom><numeric name="max_contact_points" data="{max_contact_points}"/></custom>')
    option = (f'<option timestep="0.01" integrator="{_INTEGRATORS[integrator]}" '
              f'solver="{_SOLVERS[solver]}" iterations="{iterations}" '
              f'ls_iterations="{ls_iterations}" cone="{_CONES[cone]}"/>')
    tail = (f"<actuator>\n    {motors}\n  </actuator>\n"
            f"  <contact>\n    {pairs}\n  </contact>\n  {custom}")
    return maze_lib.maze_mjcf(spec, ant_body(), option=option, default=_DEFAULT, actuator=tail,
                              extra_worldbody=_local_wall_bodies(spec), wall_rgba=wall_rgba,
                              model_name="ant_maze")


def local_wall_positions(spec: maze_lib.MazeSpec, wall: jax.Array, xy: jax.Array) -> jax.Array:
    """Centres ``(N_LOCAL_WALLS, 3)`` of the local wall boxes for a torso at ``xy``.

    ``wall`` is the ``(rows + 2, cols + 2)`` bool grid padded with a ring of walls. The block is
    the torso's cell and its neighbours towards the torso's nearest cell corner; the three cells
    other than the torso's own get a box when they are walls, else a parked one.
    """
    i0, j0 = spec.start_cell
    s = spec.scale
    u, v = xy[0] / s, xy[1] / s
    col, row = jnp.floor(u + 0.5), jnp.floor(v + 0.5)
    sx = jnp.where(u >= col, 1.0, -1.0)
    sy = jnp.where(v >= row, 1.0, -1.0)
    dcol = jnp.array([sx, 0.0, sx])
    drow = jnp.array([0.0, sy, sy])
    c, r = col + dcol, row + drow  # in start-relative cell units
    ic = jnp.clip(r + i0 + 1, 0, wall.shape[0] - 1).astype(jnp.int32)
    jc = jnp.clip(c + j0 + 1, 0, wall.shape[1] - 1).astype(jnp.int32)
    is_wall = wall[ic, jc]
    centre = jnp.stack([c * s, r * s, jnp.full_like(c, 1.0)], axis=-1)
    parked = jnp.array([0.0, 0.0, PARK_Z])
    return jnp.where(is_wall[:, None], centre, parked)


@struct.dataclass
class State:
    """One ant-maze env (vmap for a batch). Goal and observation are full observations."""

    obs: jax.Array  # (29,) qpos[:15] ++ qvel[:14]
    reward: jax.Array  # () 0 when the goal is reached, else -1
    done: jax.Array  # () float32, 1 at the horizon or on divergence
    goal: jax.Array  # (29,) the episode's goal observation
    qpos: jax.Array  # (15,)
    qvel: jax.Array  # (14,)
    qacc_warmstart: jax.Array  # (14,) the constraint solver's warm start (MuJoCo keeps it too)
    t: jax.Array  # () int32 steps taken
    info: dict[str, Any] = struct.field(default_factory=dict)


class AntMazeEnv(XYGoalTask):
    """An ant maze env; pure ``reset``/``step`` (jit- and vmap-able).

    Physics options (``solver``, ``iterations``, ``ls_iterations``, ``integrator``, ``cone``,
    ``max_contact_points``) go into the XML, so MuJoCo C and MJX step the same model.
    """

    agent = "ant"

    def __init__(self, grid, *, name: str = "AntMaze", horizon: int = 350,
                 goal_radius: float = 1.0, scale: float = 4.0, frame_skip: int = 5,
                 solver: str = "newton", iterations: int = 4, ls_iterations: int = 4,
                 integrator: str = "euler", cone: str = "elliptic", max_contact_points: int = 8,
                 diverge_limit: float = 1e3, z_range=(0.05, 3.0), wall_rgba=None):
        for field, value, allowed in (("solver", solver, _SOLVERS),
                                      ("integrator", integrator, _INTEGRATORS),
                                      ("cone", cone, _CONES)):
            if value not in allowed:
                raise ValueError(f"{field}: must be one of {sorted(allowed)}, got {value!r}")
        for field, value in (("horizon", horizon), ("frame_skip", frame_skip),
                             ("iterations", iterations), ("ls_iterations", ls_iterations),
                             ("max_contact_points", 1 if max_contact_points is None
                              else max_contact_points)):
            if not (isinstance(value, (int, np.integer)) and value > 0):
                raise ValueError(f"{field}: must be a positive integer, got {value!r}")
        if not goal_radius > 0:
            raise ValueError(f"goal_radius: must be positive, got {goal_radius!r}")
        if not diverge_limit > 0:
            raise ValueError(f"diverge_limit: must be positive, got {diverge_limit!r}")
        if len(z_range) != 2 or not z_range[0] < z_range[1]:
            raise ValueError(f"z_range: must be (low, high) with low < high, got {z_range!r}")
        self.name = name
        self.spec = maze_lib.parse_grid(grid, scale)
        if self.spec.scale / 2 <= ANT_REACH:
            raise ValueError(f"scale: must exceed 2 * ANT_REACH = {2 * ANT_REACH} so that the "
                             f"local walls cover every wall the ant can touch, got {scale!r}")
        self.horizon = int(horizon)
        self.goal_radius = float(goal_radius)
        self.frame_skip = int(frame_skip)
        self.diverge_limit = float(diverge_limit)
        self.z_range = (float(z_range[0]), float(z_range[1]))
        self.physics_options = dict(solver=solver, iterations=int(iterations),
                                    ls_iterations=int(ls_iterations), integrator=integrator,
                                    cone=cone, max_contact_points=max_contact_points)
        self.xml = ant_maze_xml(self.spec, wall_rgba=wall_rgba, **self.physics_options)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        self.mjx_model = mjx.put_model(self.mj_model)
        self._data0 = mjx.make_data(self.mjx_model)
        if (self.mj_model.nq, self.mj_model.nv, self.mj_model.nu) != (15, 14, 8):
            raise AssertionError("ant model: expected nq 15, nv 14, nu 8")
        self.observation_size = 29
        self.action_size = 8
        self.action_low = -np.ones(8, np.float32)
        self.action_high = np.ones(8, np.float32)
        self.qpos0 = np.asarray(self.mj_model.qpos0, np.float32)  # standing pose at the origin
        goals = np.zeros((len(self.spec.goal_cells), 29), np.float32)
        goals[:, :15] = self.qpos0
        goals[:, :2] = self.spec.goals_xy
        self.final_goals = goals
        self.wall_grid = np.pad(~self.spec.free, 1, constant_values=True)
        # jitted once per env, as the point's MJX step: later traces of ``step`` reuse its jaxpr
        self._physics = jax.jit(self._physics_impl)

    def reference_xml(self, full_walls: bool = True) -> str:
        """This env's XML, or with ``full_walls`` the brute-force model in which every wall cell
        collides with the ant (for MuJoCo C references; see the module doc)."""
        return ant_maze_xml(self.spec, full_walls=full_walls, **self.physics_options)

    # ----------------------------------------------------------------- dynamics
    def local_walls(self, xy: jax.Array) -> jax.Array:
        """Mocap positions ``(N_LOCAL_WALLS, 3)`` of the wall boxes near a torso at ``xy``."""
        return local_wall_positions(self.spec, jnp.asarray(self.wall_grid), xy)

    def physics(self, qpos, qvel, qacc_warmstart, ctrl):
        """``frame_skip`` MJX steps from ``(qpos, qvel, qacc_warmstart)`` under ``ctrl``; returns
        the three after them. The local walls follow the torso before every step."""
        return self._physics(qpos, qvel, qacc_warmstart, ctrl)

    def _physics_impl(self, qpos, qvel, qacc_warmstart, ctrl):
        m = self.mjx_model

        def substep(d, _):
            d = d.replace(mocap_pos=self.local_walls(d.qpos[:2]))
            return mjx.step(m, d), None

        dt = self._data0.qpos.dtype  # float32, or float64 under jax_enable_x64
        d = self._data0.replace(qpos=qpos.astype(dt), qvel=qvel.astype(dt),
                                qacc_warmstart=qacc_warmstart.astype(dt), ctrl=ctrl.astype(dt))
        d, _ = jax.lax.scan(substep, d, None, length=self.frame_skip)
        return d.qpos, d.qvel, d.qacc_warmstart

    def _obs(self, qpos, qvel):
        return jnp.concatenate([qpos[:15], qvel[:14]]).astype(jnp.float32)

    def healthy(self, qpos, qvel) -> jax.Array:
        """False where the simulation diverged: non-finite or huge values, torso z out of range."""
        x = jnp.concatenate([qpos, qvel])
        ok = jnp.all(jnp.isfinite(x)) & jnp.all(jnp.abs(x) < self.diverge_limit)
        return ok & (qpos[2] > self.z_range[0]) & (qpos[2] < self.z_range[1])

    def _place(self, state: State, xy: jax.Array, key: jax.Array) -> State:
        """The ant's torso moved to ``xy`` and turned about z by a yaw uniform in [-pi, pi]
        (pose noise and velocities kept)."""
        yaw = jax.random.uniform(key, (), jnp.float32, -jnp.pi, jnp.pi)
        w1, z1 = jnp.cos(yaw / 2), jnp.sin(yaw / 2)  # (w, 0, 0, z) times the reset quaternion
        w, x, y, z = state.qpos[3], state.qpos[4], state.qpos[5], state.qpos[6]
        quat = jnp.stack([w1 * w - z1 * z, w1 * x - z1 * y, w1 * y + z1 * x, w1 * z + z1 * w])
        qpos = state.qpos.at[:2].set(xy.astype(state.qpos.dtype)).at[3:7].set(
            quat.astype(state.qpos.dtype))
        return state.replace(qpos=qpos, obs=self._obs(qpos, state.qvel))

    def reset(self, key: jax.Array, goal: jax.Array | None = None) -> State:
        """Start at the origin in the standing pose plus noise (qpos +-0.1 uniform, qvel
        N(0, 0.1^2)); ``goal`` (an observation) or, if None, a random final goal."""
        k_pos, k_vel, k_goal = jax.random.split(key, 3)
        dt = self._data0.qpos.dtype
        qpos = jnp.asarray(self.qpos0, dt) + jax.random.uniform(
            k_pos, (15,), dt, -RESET_POS_NOISE, RESET_POS_NOISE)
        qpos = qpos.at[3:7].set(qpos[3:7] / jnp.linalg.norm(qpos[3:7]))  # a unit quaternion (ours)
        qvel = RESET_VEL_NOISE * jax.random.normal(k_vel, (14,), dt)
        goal = self.episode_goal(k_goal, goal)
        obs = self._obs(qpos, qvel)
        reached = self.goal_reached(obs, goal)
        return State(obs=obs, reward=reached.astype(jnp.float32) - 1.0, done=jnp.float32(0.0),
                     goal=goal, qpos=qpos, qvel=qvel, qacc_warmstart=jnp.zeros(14, dt),
                     t=jnp.int32(0), info={"success": reached.astype(jnp.float32),
                                           "diverged": jnp.float32(0.0)})

    def step(self, state: State, action: jax.Array) -> State:
        """One env step: ``frame_skip`` physics steps with ``ctrl = clip(action, -1, 1)``."""
        ctrl = jnp.clip(action, self.action_low, self.action_high)
        qpos, qvel, warm = self.physics(state.qpos, state.qvel, state.qacc_warmstart, ctrl)
        ok = self.healthy(qpos, qvel) & jnp.all(jnp.isfinite(warm))
        # On divergence keep the previous state, sanitised (it may itself be out of range).
        lim = self.diverge_limit
        keep = lambda x: jnp.clip(jnp.nan_to_num(x, posinf=lim, neginf=-lim), -lim, lim)
        qpos = jnp.where(ok, qpos, keep(state.qpos)).astype(state.qpos.dtype)
        qvel = jnp.where(ok, qvel, keep(state.qvel)).astype(state.qvel.dtype)
        warm = jnp.where(ok, warm, 0.0).astype(state.qacc_warmstart.dtype)
        obs = self._obs(qpos, qvel)
        reached = self.goal_reached(obs, state.goal)
        t = state.t + 1
        done = (t >= self.horizon) | ~ok
        diverged = (~ok).astype(jnp.float32)
        return state.replace(obs=obs, reward=reached.astype(jnp.float32) - 1.0,
                             done=done.astype(jnp.float32), qpos=qpos, qvel=qvel,
                             qacc_warmstart=warm, t=t,
                             info={"success": reached.astype(jnp.float32), "diverged": diverged})

    def __repr__(self):
        return (f"AntMazeEnv({self.name!r}, horizon={self.horizon}, "
                f"goal_radius={self.goal_radius}, n_goals={len(self.final_goals)})")


def _ant(name, grid_name, horizon):
    def factory(**overrides):
        import envs_mjx
        grid = getattr(envs_mjx, grid_name)
        kw = {"name": name, "horizon": horizon, "goal_radius": 1.0, **overrides}
        return AntMazeEnv(grid, **kw)
    return factory


def _register():
    import envs_mjx  # the package imports this module at the end of its own import
    envs_mjx.register("AntUMaze", _ant("AntUMaze", "N_MAZE", 350))
    envs_mjx.register("Ant2WayMaze", _ant("Ant2WayMaze", "TWO_WAY_MAZE", 200))


_register()
