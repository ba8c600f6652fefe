"""Image observations for the point mazes: ``PointNMaze-Viz`` and ``PointSpiralMaze-Viz``.

:class:`VisionPointMazeEnv` wraps :class:`envs_mjx.point.PointMazeEnv` (same dynamics, same
physics model) and renders a 64x64 RGB uint8 image of every state inside the jitted step with
:mod:`envs_mjx.render`. The contract (ours; SPEC section 1 asks that every stored image keep the
simulator state it was rendered from):

- ``state.obs`` is the image ``(64, 64, 3) uint8`` and ``state.goal`` the goal's image; the
  policy sees these. ``state.state_obs`` / ``state.goal_state`` are the underlying 6-d point
  observations ``[x, y, theta, vx, vy, vtheta]`` they were rendered from.
- The success test and reward work on the 6-d states: ``goal_reached``, ``reward``, ``xy`` and
  ``goal_noise_xy`` take states, ``final_goals`` are ``(n_goals, 6)`` states, and
  ``reset(key, goal)`` takes a goal *state* (it renders the goal image itself, so a goal with
  curriculum noise on its x-y gets a true image). ``render_state(states (..., 6))`` gives the
  images of any states (goal images, landmarks).
- ``observation_size = 64*64*3``, ``observation_shape = (64, 64, 3)``, ``observation_dtype``
  uint8, ``state_size = 6``; ``action_*``, ``horizon`` and ``goal_radius`` as the point env.

The drawn agent (``sphere_radius``, ``arrow_scale``) lives only in the render model
``render_model``: the physics model and the wall rule's 0.4 collision radius are those of the
state env. The ego camera does not see the agent itself (MuJoCo's ``bodyexclude``).
"""

from __future__ import annotations

import colorsys
import functools
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

from envs_mjx import point as point_lib
from envs_mjx.task import XYGoalTask
from envs_mjx import render as render_lib


def wall_colours(spec):
    """``(i, j) -> rgba``: a colour per wall cell so that places can be told apart. The k-th wall
    of ``spec.wall_cells()`` gets hue ``k * golden ratio`` (mod 1), so walls near each other in
    that row-major list differ most, with value and saturation alternating over k as well."""
    index = {cell: k for k, cell in enumerate(spec.wall_cells(border=True))}

    def colour(i: int, j: int) -> tuple[float, float, float, float]:
        k = index[(i, j)]
        hue = (k * 0.6180339887) % 1.0
        sat = 0.75 if (k // 2) % 2 == 0 else 0.45
        value = 0.9 if k % 2 == 0 else 0.65
        return (*colorsys.hsv_to_rgb(hue, sat, value), 1.0)
    return colour


@struct.dataclass
class VisionState:
    """One image point-maze env (vmap for a batch)."""

    obs: jax.Array  # (S, S, 3) uint8 image of state_obs
    goal: jax.Array  # (S, S, 3) uint8 image of goal_state
    reward: jax.Array  # () 0 when the goal state is reached, else -1
    done: jax.Array  # () float32, 1 at the horizon
    inner: point_lib.State  # the point env's state: the 6-d obs and goal, qpos, qvel, t
    info: dict[str, Any] = struct.field(default_factory=dict)

    @property
    def state_obs(self) -> jax.Array:
        """(6,) the simulator state ``obs`` was rendered from."""
        return self.inner.obs

    @property
    def goal_state(self) -> jax.Array:
        """(6,) the goal state ``goal`` was rendered from."""
        return self.inner.goal


def _with_camera(xml: str, camera: render_lib.Camera) -> str:
    """Add the renderer's camera to the MJCF so MuJoCo can render the same view."""
    cam = render_lib.camera_mjcf(camera)
    anchor = '<joint name="ballx"' if camera.mode in render_lib.AGENT_CAMERAS else "</worldbody>"
    if anchor not in xml:
        raise ValueError(f"xml: cannot place the camera, {anchor!r} not found in the model")
    return xml.replace(anchor, cam + "\n      " + anchor, 1)


GOAL_HEADINGS = ("zero", "random")


class VisionPointMazeEnv(XYGoalTask):
    """A point maze seen through a 64x64 camera; pure ``reset``/``step`` (jit- and vmap-able).

    ``camera`` is ``"ego"`` (on the agent, along its heading; ``fov_deg``, ``tilt_deg``,
    ``camera_height``), ``"track"`` (ours: posed as ``"ego"`` but along the fixed world
    heading ``yaw_deg``, seeing the agent; :mod:`envs_mjx.render`) or ``"topdown"``
    (orthographic over the whole maze). ``colour_walls``
    paints each wall cell its own colour (:func:`wall_colours`). ``sphere_radius`` and
    ``arrow_scale`` size the drawn agent only. ``goal_heading`` (ours) is the heading the
    final goal's image is rendered with when ``reset`` draws the goal: ``"zero"`` (facing +x,
    as :attr:`final_goals` holds it) or ``"random"`` (uniform in [-pi, pi) per reset, so the
    goal image shows the goal's place from any side, as the agent's own images do; the success
    test reads the x-y only either way). Other keyword arguments (``action_mode``,
    ``physics``, ...) go to :class:`envs_mjx.point.PointMazeEnv`.
    """

    agent = "point"

    def __init__(self, grid, *, name: str = "PointMaze-Viz", camera: str = "ego",
                 horizon: int = 200, goal_radius: float = 0.5, image_size: int = 64,
                 fov_deg: float = 90.0, tilt_deg: float = 20.0, camera_height: float = 1.0,
                 yaw_deg: float = 90.0, colour_walls: bool = False, sphere_radius: float = 0.5,
                 arrow_scale: float = 1.0, goal_heading: str = "zero", **point_kwargs):
        if goal_heading not in GOAL_HEADINGS:
            raise ValueError(f"goal_heading: must be one of {GOAL_HEADINGS}, got {goal_heading!r}")
        self.goal_heading = goal_heading
        if camera not in render_lib.MODES:
            raise ValueError(f"camera: must be one of {render_lib.MODES}, got {camera!r}")
        if not sphere_radius > 0:
            raise ValueError(f"sphere_radius: must be positive, got {sphere_radius!r}")
        if not arrow_scale > 0:
            raise ValueError(f"arrow_scale: must be positive, got {arrow_scale!r}")
        if "wall_rgba" in point_kwargs:
            raise ValueError("wall_rgba: set by the vision env, use colour_walls=True/False")
        self.inner = point_lib.PointMazeEnv(grid, name=name, horizon=horizon,
                                            goal_radius=goal_radius, **point_kwargs)
        self.name, self.spec = name, self.inner.spec
        if camera in render_lib.AGENT_CAMERAS:
            self.camera = render_lib.Camera(camera, size=image_size, fov_deg=fov_deg,
                                            tilt_deg=tilt_deg, height=camera_height,
                                            yaw_deg=yaw_deg)
        else:
            self.camera = render_lib.topdown_camera(self.spec.extent, size=image_size)
        xml = point_lib.point_maze_xml(self.spec, sphere_radius, arrow_scale,
                                       wall_colours(self.spec) if colour_walls else None)
        self.render_xml = _with_camera(xml, self.camera)
        self.render_model = mujoco.MjModel.from_xml_string(self.render_xml)
        self.renderer = render_lib.Renderer(render_lib.scene_from_model(self.render_model),
                                            self.camera)
        self.observation_shape = self.renderer.shape
        self.observation_size = int(np.prod(self.observation_shape))
        self.observation_dtype = np.uint8
        self.state_size = self.inner.observation_size
        self.action_size = self.inner.action_size
        self.action_low, self.action_high = self.inner.action_low, self.inner.action_high
        self.action_mode = self.inner.action_mode
        self.horizon, self.goal_radius = self.inner.horizon, self.inner.goal_radius
        self.final_goals = self.inner.final_goals  # (n_goals, 6) states

    # goals, success test and reward act on the underlying 6-d states (XYGoalTask)

    def final_goal_samples(self, key: jax.Array, n: int, settle_steps: int = 10,
                           like: jax.Array | None = None) -> jax.Array:
        """Final-goal example *states* ``(n, 6)`` (the point env's, ``like`` states too; render
        them for images)."""
        return self.inner.final_goal_samples(key, n, settle_steps, like)

    # ----------------------------------------------------------------- images
    def render_state(self, state_obs: jax.Array) -> jax.Array:
        """uint8 images ``(..., S, S, 3)`` of point states ``(..., 6)`` (any leading dims)."""
        state_obs = jnp.asarray(state_obs, jnp.float32)
        if state_obs.shape[-1] != self.state_size:
            raise ValueError(f"state_obs: last dim must be {self.state_size}, "
                             f"got shape {state_obs.shape}")
        lead = state_obs.shape[:-1]
        flat = state_obs.reshape(-1, self.state_size)[:, :3]  # qpos = (x, y, theta)
        imgs = jax.vmap(self.renderer.render)(flat)
        return imgs.reshape(*lead, *self.observation_shape)

    def in_free_space(self, xy: jax.Array, margin: float = point_lib.AGENT_RADIUS) -> jax.Array:
        """The point env's :meth:`~envs_mjx.point.PointMazeEnv.in_free_space`."""
        return self.inner.in_free_space(xy, margin)

    @functools.cached_property
    def final_goal_images(self) -> np.ndarray:
        """(n_goals, S, S, 3) uint8 images of :attr:`final_goals`."""
        return np.asarray(jax.jit(self.render_state)(self.final_goals))

    # ----------------------------------------------------------------- dynamics
    def _wrap(self, inner: point_lib.State, goal_image: jax.Array,
              obs_image: jax.Array | None = None) -> VisionState:
        obs = self.renderer.render(inner.qpos) if obs_image is None else obs_image
        return VisionState(obs=obs, goal=goal_image, reward=inner.reward, done=inner.done,
                           inner=inner, info=inner.info)

    def reset(self, key: jax.Array, goal: jax.Array | None = None) -> VisionState:
        """Start near the origin; ``goal`` is a goal *state* (6,) or, if None, a random final
        goal (rendered at a uniform heading with ``goal_heading="random"``; a given ``goal``
        keeps its own). Renders the first observation and the goal image in one (vmapped)
        renderer call, so a traced reset holds one copy of the renderer, not two."""
        inner = self.inner.reset(key, goal)
        if goal is None and self.goal_heading == "random":
            heading = jax.random.uniform(jax.random.fold_in(key, 1), (), jnp.float32,
                                         -jnp.pi, jnp.pi)
            inner = inner.replace(goal=inner.goal.at[2].set(heading))
        imgs = jax.vmap(self.renderer.render)(jnp.stack([inner.qpos, inner.goal[:3]]))
        return self._wrap(inner, imgs[1], obs_image=imgs[0])

    def step(self, state: VisionState, action: jax.Array) -> VisionState:
        """The point env's step on the underlying state, then the new image."""
        return self._wrap(self.inner.step(state.inner, action), state.goal)

    def __repr__(self):
        return (f"VisionPointMazeEnv({self.name!r}, camera={self.camera.mode!r}, "
                f"horizon={self.horizon}, image={self.observation_shape})")


def _factory(name, grid, **fixed):
    def factory(**overrides):
        return VisionPointMazeEnv(grid, **{"name": name, **fixed, **overrides})
    return factory


def _register():
    from envs_mjx import N_MAZE, SPIRAL_MAZE, register  # defined before __init__ imports us
    register("PointNMaze-Viz", _factory("PointNMaze-Viz", N_MAZE, camera="ego", horizon=200,
                                        goal_radius=0.5, colour_walls=True))
    register("PointSpiralMaze-Viz", _factory(
        "PointSpiralMaze-Viz", SPIRAL_MAZE, camera="topdown", horizon=250, goal_radius=0.5,
        action_mode="global_xy", sphere_radius=1.0, arrow_scale=2.0))


_register()
