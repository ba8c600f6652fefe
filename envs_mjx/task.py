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
    # Observation entries the success test ignores that final-goal examples spread uniformly
    # over: ((index, low, high), ...). The point sets its heading; see final_goal_samples.
    goal_free_dims: tuple = ()

    def episode_goal(self, key: jax.Array, goal: jax.Array | None) -> jax.Array:
        """The goal handed to ``reset`` as float32, or a final goal drawn uniformly if None."""
        if goal is None:
            idx = jax.random.randint(key, (), 0, self.final_goals.shape[0])
            goal = jnp.asarray(self.final_goals)[idx]
        return jnp.asarray(goal, jnp.float32)

    def final_goal_samples(self, key: jax.Array, n: int) -> jax.Array:
        """``n`` example observations of the final goal(s) (the paper's "samples of the final
        goals", for the KDE of Eq. 6): (n, obs_size) float32.

        Ours (the paper does not say how its state-env examples look): a goal drawn uniformly
        among ``final_goals``, its x-y moved uniformly within the success disc, and each entry
        of ``goal_free_dims`` drawn uniformly in its range; the rest as in ``final_goals``. So
        the examples are observations the success test accepts, not a single point whose
        heading and velocities no visited state matches.
        """
        if not (isinstance(n, (int, np.integer)) and n > 0):
            raise ValueError(f"n: must be a positive integer, got {n!r}")
        k_idx, k_r, k_phi, k_free = jax.random.split(key, 4)
        goals = jnp.asarray(self.final_goals, jnp.float32)
        g = goals[jax.random.randint(k_idx, (n,), 0, goals.shape[0])]
        r = self.goal_radius * jnp.sqrt(jax.random.uniform(k_r, (n,)))
        phi = jax.random.uniform(k_phi, (n,), minval=-jnp.pi, maxval=jnp.pi)
        g = g.at[:, :2].add(jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi)], -1))
        for k, (i, lo, hi) in zip(jax.random.split(k_free, max(len(self.goal_free_dims), 1)),
                                  self.goal_free_dims):
            g = g.at[:, i].set(jax.random.uniform(k, (n,), minval=lo, maxval=hi))
        return g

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
