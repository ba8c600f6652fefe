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
    The class using it sets ``self.goal_radius`` and ``final_goals`` and has ``reset``, ``step``,
    ``action_size`` and ``_place(state, xy, key)`` (the agent moved to ``xy`` with a uniformly
    random heading, for :meth:`final_goal_samples`)."""

    goal_radius: float
    final_goals: np.ndarray  # (n_goals, obs_size)

    def episode_goal(self, key: jax.Array, goal: jax.Array | None) -> jax.Array:
        """The goal handed to ``reset`` as float32, or a final goal drawn uniformly if None."""
        if goal is None:
            idx = jax.random.randint(key, (), 0, self.final_goals.shape[0])
            goal = jnp.asarray(self.final_goals)[idx]
        return jnp.asarray(goal, jnp.float32)

    def final_goal_samples(self, key: jax.Array, n: int, settle_steps: int = 10,
                           like: jax.Array | None = None) -> jax.Array:
        """``n`` example observations of the final goal(s) (the paper's "samples of the final
        goals", for the KDE of Eq. 6): (n, obs_size) float32.

        Ours (the paper does not say how its state-env examples look). Each example is placed
        at a goal drawn uniformly among ``final_goals``, its x-y uniform in the success disc.
        With ``like`` ((n, obs_size) observations, e.g. achieved ones): those observations
        moved there, everything but the x-y kept -- the goal as the agent's own states would
        show it, so the KL of Eq. 6 measures whether the agent covers the success region and
        not whether it arrives with one particular heading or speed. Without: an observation
        the env itself produces of its agent at rest at the goal. Reset the agent (so its
        pose and velocity noise are the reset's), move it there with a uniform heading
        (``_place``), then take ``settle_steps`` steps with a zero action and put the x-y back
        where it was drawn (the goal cell is open, so the drift carries no information). So every example
        passes the success test, and the entries the test ignores (heading, velocities, joint
        angles) are spread as the env spreads them rather than pinned to one value that no
        visited state matches.
        """
        if not (isinstance(n, (int, np.integer)) and n > 0):
            raise ValueError(f"n: must be a positive integer, got {n!r}")
        if not (isinstance(settle_steps, (int, np.integer)) and settle_steps >= 0):
            raise ValueError(f"settle_steps: must be an integer >= 0, got {settle_steps!r}")
        zero = jnp.zeros((self.action_size,), jnp.float32)

        def goal_xy(k):
            k_idx, k_r, k_phi = jax.random.split(k, 3)
            g = self.episode_goal(k_idx, None)  # a final goal drawn uniformly
            r = self.goal_radius * jnp.sqrt(jax.random.uniform(k_r))
            phi = jax.random.uniform(k_phi, minval=-jnp.pi, maxval=jnp.pi)
            return g[:2] + r * jnp.stack([jnp.cos(phi), jnp.sin(phi)])

        if like is not None:
            if like.ndim != 2 or like.shape[0] != n:
                raise ValueError(f"like: must be (n={n}, obs_size), got {like.shape}")
            xy = jax.vmap(goal_xy)(jax.random.split(key, n))
            return jnp.asarray(like, jnp.float32).at[:, :2].set(xy)

        def one(k):
            k_reset, k_xy, k_head = jax.random.split(k, 3)
            state = self.reset(k_reset, jnp.asarray(self.final_goals[0], jnp.float32))
            xy = goal_xy(k_xy)
            state = self._place(state, xy, k_head)
            state = jax.lax.fori_loop(0, settle_steps, lambda _, s: self.step(s, zero), state)
            return state.obs.at[:2].set(xy)  # undo the settling drift (an open goal cell)

        return jax.vmap(one)(jax.random.split(key, n))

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
