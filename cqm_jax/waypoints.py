"""Per-step waypoint following (paper Sec. 4.3 "Planning over the graph", Alg. 1 lines 12-15).

Inside the rollout scan, once per env step and before acting: the agent chases
``plan.waypoints[index]``; it moves on to the next entry when the current one is reached or when
it has spent ``TemporalDist(w_{i-1} -> w_i)`` steps (``plan.budgets[index]``) on it, and never
moves past the last entry (the goal). At most one advance per step. Pure; vmap over envs.
"""
from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from cqm_jax.graph import Plan


@struct.dataclass
class WaypointState:
    index: jax.Array  # () int32 entry of plan.waypoints being chased
    steps_on_current: jax.Array  # () int32 env steps already spent on that entry


def init_waypoints() -> WaypointState:
    """Start of an episode: chase the first entry, no steps spent."""
    return WaypointState(index=jnp.asarray(0, jnp.int32),
                         steps_on_current=jnp.asarray(0, jnp.int32))


def advance_waypoint(wp_state: WaypointState, achieved_obs: jax.Array, plan: Plan,
                     goal_reached_fn: Callable[[jax.Array, jax.Array], jax.Array]):
    """Alg. 1 lines 12-15 for one step; returns ``(wp_state, current_goal_obs)``.

    Call with the observation ``o_t`` before choosing ``a_t``; act on
    ``pi(o_t, current_goal_obs)``. The entry advances when ``index < count - 1`` and
    (``goal_reached_fn(o_t, w_index)`` (the trainer's: x-y within ``waypoint_radius``) or
    ``steps_on_current >= budgets[index]``, i.e. it already had its budget of steps). The
    returned state counts the step about to be taken.
    """
    idx, steps = wp_state.index, wp_state.steps_on_current
    last = jnp.maximum(plan.count - 1, 0)
    reached = goal_reached_fn(achieved_obs, plan.waypoints[idx])
    timed_out = steps.astype(jnp.float32) >= plan.budgets[idx]
    move = (idx < last) & (jnp.asarray(reached, bool) | timed_out)
    idx = jnp.where(move, idx + 1, jnp.minimum(idx, last)).astype(jnp.int32)
    steps = jnp.where(move, 0, steps) + 1
    return WaypointState(index=idx, steps_on_current=steps.astype(jnp.int32)), plan.waypoints[idx]
