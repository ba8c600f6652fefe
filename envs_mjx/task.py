"""The goal-reaching task shared by every maze env: its success test is the only prior (SPEC 1).

A goal ``g`` (an observation) is reached from observation ``o`` when their x-y parts (the first
two entries) lie within ``goal_radius``; the reward is 0 then and -1 otherwise.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


class XYGoalTask:
    """Mixin: batched success test and reward on observations whose first two entries are x-y.
    The class using it sets ``self.goal_radius``."""

    goal_radius: float
    final_goals: np.ndarray  # (n_goals, obs_size)

    def episode_goal(self, key: jax.Array, goal: jax.Array | None) -> jax.Array:
        """The goal handed to ``reset`` as float32, or a final goal drawn uniformly if None."""
        if goal is None:
            idx = jax.random.randint(key, (), 0, self.final_goals.shape[0])
            goal = jnp.asarray(self.final_goals)[idx]
        return jnp.asarray(goal, jnp.float32)

    @staticmethod
    def xy(obs: jax.Array) -> jax.Array:
        """The x-y part of observations (..., obs_size) -> (..., 2); for metrics and the test."""
        return obs[..., :2]

    def goal_reached(self, achieved: jax.Array, goal: jax.Array) -> jax.Array:
        """True where the x-y parts lie within the success radius (batched)."""
        d = jnp.linalg.norm(self.xy(achieved) - self.xy(goal), axis=-1)
        return d <= self.goal_radius

    def reward(self, achieved: jax.Array, goal: jax.Array) -> jax.Array:
        """0 where the goal is reached, -1 otherwise (batched)."""
        return self.goal_reached(achieved, goal).astype(jnp.float32) - 1.0

    @staticmethod
    def goal_noise_xy(goal: jax.Array, noise_xy: jax.Array) -> jax.Array:
        """Add an x-y offset to a goal observation (curriculum noise)."""
        return goal.at[..., :2].add(noise_xy)
