"""The point agent in a maze (the rllab/HIRO point as the CQM authors' code has it; SPEC section 1).

Each env step:
  1. ``theta += a1`` (wrapped to [-pi, pi]), ``x += cos(theta) a0``, ``y += sin(theta) a0``
     (or, in ``action_mode="global_xy"``, ``x += dx``, ``y += dy``), velocities clipped to +-10;
  2. that state is set and one MJX physics step integrates it (RK4, timestep 0.02): this moves
     the agent by the small velocities left by reset noise, which floor friction damps;
  3. the wall rule acts on the x-y move from the old position (:func:`wall_rule`).

The physics state kept between steps is ``(qpos, qvel)`` only (ours): every step sets the state
anyway, the point has no actuators and its only contact is the floor, so a fresh ``mjx.Data``
per step computes the same thing while the batched state stays 12 floats wide. The MJCF walls
are boxes for rendering and ray casting; the sphere does not collide with them (its walls are the
kinematic rule, as in the authors' code).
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

AGENT_RADIUS = 0.4  # collision radius of the wall rule
RESTITUTION = 0.8
VEL_LIMIT = 10.0
RESET_POS_NOISE = 0.1
RESET_VEL_NOISE = 0.1

_POINT_OPTION = '<option timestep="0.02" integrator="RK4"/>'
_POINT_DEFAULT = """<default>
    <joint armature="0" damping="0" limited="false"/>
    <geom condim="3" density="100" friction="1 0.5 0.5" margin="0" rgba="0.8 0.6 0.4 1"/>
  </default>"""


def point_body(sphere_radius: float = 0.5, arrow_scale: float = 1.0) -> str:
    """The point's body: a sphere resting on the floor and a small box as its heading arrow.

    The sphere collides with the floor only (contype 1 / conaffinity 1; walls use bit 2). The
    arrow is visual (no contacts, ours: it never touches anything in the authors' model either).

    The sphere carries a contact margin of 0.01 (ours, measured): resting exactly on the floor,
    its contact distance is 0 up to rounding, so the contact switched on and off with float noise
    (MuJoCo's C in float64 and MJX in float32 disagreed by 40% on the velocities). With the margin
    the contact is always active and the two agree to 2e-7 (tests/test_point.py).
    """
    r = sphere_radius
    a = arrow_scale
    return f"""<body name="torso" pos="0 0 0">
      <geom name="pointbody" type="sphere" size="{r}" pos="0 0 {r}" solimp="0.9 0.99 0.001"
            margin="0.01" contype="1" conaffinity="1" rgba="0.9 0.3 0.2 1"/>
      <geom name="pointarrow" type="box" size="{0.5 * a} {0.1 * a} {0.1 * a}" pos="{0.6 * a} 0 {r}"
            contype="0" conaffinity="0" rgba="0.2 0.2 0.9 1"/>
      <joint name="ballx" type="slide" axis="1 0 0" pos="0 0 0"/>
      <joint name="bally" type="slide" axis="0 1 0" pos="0 0 0"/>
      <joint name="rot" type="hinge" axis="0 0 1" pos="0 0 0" limited="false"/>
    </body>"""


def point_maze_xml(spec: maze_lib.MazeSpec, sphere_radius: float = 0.5, arrow_scale: float = 1.0,
                   wall_rgba=None) -> str:
    """The MJCF of the point in ``spec``'s maze."""
    return maze_lib.maze_mjcf(spec, point_body(sphere_radius, arrow_scale), option=_POINT_OPTION,
                              default=_POINT_DEFAULT, wall_rgba=wall_rgba, model_name="point_maze")


@struct.dataclass
class State:
    """One point-maze env (vmap for a batch). Goal and observation are full observations."""

    obs: jax.Array  # (6,) [x, y, theta, vx, vy, vtheta]
    reward: jax.Array  # () 0 when the goal is reached, else -1
    done: jax.Array  # () float32, 1 at the horizon
    goal: jax.Array  # (6,) the episode's goal observation
    qpos: jax.Array  # (3,)
    qvel: jax.Array  # (3,)
    t: jax.Array  # () int32 steps taken
    info: dict[str, Any] = struct.field(default_factory=dict)


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def segment_crossings(p0: jax.Array, p1: jax.Array, segs: jax.Array):
    """Where the move ``p0 -> p1`` meets each segment: ``(hit (S,), t (S,))``, ``t`` the fraction
    along the move. Touching counts as crossing; a move parallel to a segment never crosses it."""
    d = p1 - p0
    e = segs[:, 2:] - segs[:, :2]
    q = segs[:, :2] - p0
    den = _cross(d[0], d[1], e[:, 0], e[:, 1])
    safe = jnp.where(den == 0, 1.0, den)
    t = _cross(q[:, 0], q[:, 1], e[:, 0], e[:, 1]) / safe
    s = _cross(q[:, 0], q[:, 1], d[0], d[1]) / safe
    hit = (den != 0) & (t >= 0) & (t <= 1) & (s >= 0) & (s <= 1)
    return hit, t


def wall_rule(p0: jax.Array, p1: jax.Array, segs: jax.Array,
              restitution: float = RESTITUTION) -> jax.Array:
    """The wall rule of SPEC section 1 on the x-y move ``p0 -> p1``; returns the new position.

    If the move crosses segments, take the crossing nearest ``p0``, reflect ``p1`` across that
    segment's line and land at ``crossing + restitution * (reflection - crossing)``; if the move
    from ``p0`` to that landing still crosses a segment, stay at ``p0``.
    """
    hit, t = segment_crossings(p0, p1, segs)
    t_first = jnp.where(hit, t, jnp.inf)
    k = jnp.argmin(t_first)
    any_hit = jnp.any(hit)
    c = p0 + t[k] * (p1 - p0)
    a, b = segs[k, :2], segs[k, 2:]
    u = (b - a) / jnp.maximum(jnp.linalg.norm(b - a), 1e-12)
    rel = p1 - a
    refl = a + 2.0 * jnp.dot(rel, u) * u - rel
    landing = c + restitution * (refl - c)
    again, _ = segment_crossings(p0, landing, segs)
    bounced = jnp.where(jnp.any(again), p0, landing)
    return jnp.where(any_hit, bounced, p1)


class PointMazeEnv(XYGoalTask):
    """A point-agent maze env; pure ``reset``/``step`` (jit- and vmap-able).

    ``action_mode`` is ``"heading"`` (a0 forward in [-1, 1], a1 turn in [-0.25, 0.25]) or
    ``"global_xy"`` ((dx, dy) each in [-1, 1]; the -Viz spiral variant). ``physics=False`` skips
    the MJX step (kinematic rule only; for measuring what the physics costs, not for training).
    """

    agent = "point"

    def __init__(self, grid, *, name: str = "PointMaze", horizon: int = 150,
                 goal_radius: float = 0.5, scale: float = 4.0, action_mode: str = "heading",
                 physics: bool = True, solver_iterations: int = 4, ls_iterations: int = 8,
                 sphere_radius: float = 0.5, arrow_scale: float = 1.0, wall_rgba=None):
        if action_mode not in ("heading", "global_xy"):
            raise ValueError(f"action_mode: must be 'heading' or 'global_xy', got {action_mode!r}")
        if not (isinstance(horizon, (int, np.integer)) and horizon > 0):
            raise ValueError(f"horizon: must be a positive integer, got {horizon!r}")
        if not goal_radius > 0:
            raise ValueError(f"goal_radius: must be positive, got {goal_radius!r}")
        self.name = name
        self.spec = maze_lib.parse_grid(grid, scale)
        self.horizon = int(horizon)
        self.goal_radius = float(goal_radius)
        self.action_mode = action_mode
        self.physics = physics
        self.observation_size = 6
        self.action_size = 2
        if action_mode == "heading":
            self.action_low = np.array([-1.0, -0.25], np.float32)
            self.action_high = np.array([1.0, 0.25], np.float32)
        else:
            self.action_low = np.array([-1.0, -1.0], np.float32)
            self.action_high = np.array([1.0, 1.0], np.float32)
        goals = np.zeros((len(self.spec.goal_cells), 6), np.float32)
        goals[:, :2] = self.spec.goals_xy
        self.final_goals = goals
        self.segments = maze_lib.wall_segments(self.spec, AGENT_RADIUS)
        self.xml = point_maze_xml(self.spec, sphere_radius, arrow_scale, wall_rgba)
        self.mj_model = mujoco.MjModel.from_xml_string(self.xml)
        # Few solver iterations: the only contact is the sphere on the floor (STACK.md: 4/8 was
        # 3x faster than MuJoCo's default 100 with contacts still correct).
        self.mj_model.opt.iterations = solver_iterations
        self.mj_model.opt.ls_iterations = ls_iterations
        self.mjx_model = mjx.put_model(self.mj_model)
        # jitted once per env: every later trace of ``step`` (each trainer variant, each
        # rollout of a process) reuses its jaxpr instead of tracing MJX's Python again (a tiny
        # training chunk's re-trace 5.0 -> 3.2 s on a 2-core CPU, session 51); XLA inlines the
        # call, so what runs is the same
        self._mjx_step = jax.jit(self._mjx_step_impl)

    # ----------------------------------------------------------------- dynamics
    def _mjx_step_impl(self, qpos: jax.Array, qvel: jax.Array):
        data = mjx.make_data(self.mjx_model).replace(qpos=qpos, qvel=qvel)
        data = mjx.step(self.mjx_model, data)
        return data.qpos, data.qvel

    def _physics_step(self, qpos: jax.Array, qvel: jax.Array):
        if not self.physics:
            return qpos, qvel
        return self._mjx_step(qpos, qvel)

    def _obs(self, qpos, qvel):
        return jnp.concatenate([qpos, qvel]).astype(jnp.float32)

    def _place(self, state: State, xy: jax.Array, key: jax.Array) -> State:
        """The point moved to ``xy`` with a heading uniform in [-pi, pi] (same velocities)."""
        theta = jax.random.uniform(key, (), jnp.float32, -jnp.pi, jnp.pi)
        qpos = jnp.concatenate([xy.astype(jnp.float32), theta[None]])
        return state.replace(qpos=qpos, obs=self._obs(qpos, state.qvel))

    def reset(self, key: jax.Array, goal: jax.Array | None = None) -> State:
        """Start near the origin; ``goal`` (an observation) or, if None, a random final goal."""
        k_pos, k_vel, k_goal = jax.random.split(key, 3)
        qpos = jax.random.uniform(k_pos, (3,), jnp.float32, -RESET_POS_NOISE, RESET_POS_NOISE)
        qvel = RESET_VEL_NOISE * jax.random.normal(k_vel, (3,), jnp.float32)
        goal = self.episode_goal(k_goal, goal)
        obs = self._obs(qpos, qvel)
        reached = self.goal_reached(obs, goal)
        return State(obs=obs, reward=reached.astype(jnp.float32) - 1.0, done=jnp.float32(0.0),
                     goal=goal, qpos=qpos, qvel=qvel, t=jnp.int32(0),
                     info={"success": reached.astype(jnp.float32)})

    def step(self, state: State, action: jax.Array) -> State:
        """One env step (kinematic move, one physics step, wall rule); see the module doc."""
        action = jnp.clip(action, self.action_low, self.action_high)
        qpos, qvel = state.qpos, state.qvel
        old_xy = qpos[:2]
        if self.action_mode == "heading":
            theta = jnp.mod(qpos[2] + action[1] + jnp.pi, 2 * jnp.pi) - jnp.pi
            move = jnp.stack([jnp.cos(theta), jnp.sin(theta)]) * action[0]
        else:
            theta = qpos[2]
            move = action
        qpos = jnp.concatenate([old_xy + move, theta[None]])
        qvel = jnp.clip(qvel, -VEL_LIMIT, VEL_LIMIT)
        qpos, qvel = self._physics_step(qpos, qvel)
        new_xy = wall_rule(old_xy, qpos[:2], jnp.asarray(self.segments))
        qpos = qpos.at[:2].set(new_xy)
        obs = self._obs(qpos, qvel)
        reached = self.goal_reached(obs, state.goal)
        t = state.t + 1
        return state.replace(obs=obs, reward=reached.astype(jnp.float32) - 1.0,
                             done=(t >= self.horizon).astype(jnp.float32), qpos=qpos, qvel=qvel,
                             t=t, info={"success": reached.astype(jnp.float32)})

    def in_free_space(self, xy: jax.Array, margin: float = AGENT_RADIUS) -> jax.Array:
        """True where the point could stand at ``xy`` (..., 2): the square of half-side
        ``margin`` around it lies in free cells (the wall rule keeps the point's centre
        ``AGENT_RADIUS`` from every wall face, i.e. out of the wall cells grown by it)."""
        offs = margin * jnp.array([[1.0, 1.0], [1.0, -1.0], [-1.0, 1.0], [-1.0, -1.0]], jnp.float32)
        p = jnp.asarray(xy, jnp.float32)[..., None, :] + offs  # (..., 4, 2) the square's corners
        return ~jnp.any(self.spec.is_wall_at(p[..., 0], p[..., 1], xp=jnp), axis=-1)

    def __repr__(self):
        return (f"PointMazeEnv({self.name!r}, horizon={self.horizon}, "
                f"goal_radius={self.goal_radius}, n_goals={len(self.final_goals)})")
