"""Episode replay buffer in device memory with HER "future" relabelling (SPEC section 2, "HER").

The buffer stores whole episodes as `[episode, time]` blocks: a ring of `n_episodes = capacity //
horizon` fixed-length episodes, each with its observations `o_0..o_H`, actions `a_0..a_{H-1}` and
the goal `g_t` the agent was conditioned on at each step (with waypoints it changes within an
episode). All functions are pure over a `BufferState` pytree, so they jit, scan and `vmap` over
seeds (a leading seed axis on the state) with no change.

HER "future" (Andrychowicz et al. 2017, with the paper's 150-step cap, Appendix D table): for a
transition sampled at time t of episode e, with probability `her_ratio` the goal becomes the
achieved observation `o[e, t + 1 + floor(U * min(H - t, future_cap))]`, U ~ U[0, 1): always
strictly in the future, at most `min(H, t + future_cap)`, so it never reads past o_H. The reward is
recomputed for every sample with the env's own test, `reward_fn(o_{t+1}, g)` (0 reached, -1
otherwise); there is no termination on success (the agents bootstrap always).

Redrawing reached goals (ours, `redraw_reached = K > 0`; 0 is the paper's HER): a relabelled goal
that the transition's own start `o_t` already reaches (`reward_fn(o_t, g) == 0`) teaches only that
staying put is as good as anything, and when the agent barely moves (a random ant drifts about one
unit in an episode, inside the success radius) nearly every future goal is of that kind. With K > 0
the future time is drawn up to 1 + K times and the first draw the start does not reach is kept; when
every draw is reached, the sample keeps the goal it was conditioned on (no relabel). The trainer
applies it to the agent's batch only: the graph critic keeps its short, reached-at-once pairs, which
make its distances.

Random goals (ours, `with_random_goals`, the trainer's ``graph_random_goals`` share, 0 by
default): HER "future" only ever pairs an observation with a later one of its own episode, so a
critic never trains on two observations of different episodes, yet the landmark graph rates
exactly such pairs (its nodes come from many episodes). `with_random_goals` replaces the goal of
a share of a sampled batch by an observation drawn uniformly from every filled episode and time
(HER's "random" strategy, Andrychowicz et al. 2017) and recomputes the reward; the TD target then
bootstraps the distance of that pair like any other (most such goals are not reached: -1 a step).

Why not flashbax (0.1.3, on PyPI): its trajectory buffer appends along one time axis with no
episode boundaries and samples fixed-length sequences, so a future lookup of up to 150 steps would
mean sampling 151-step windows per transition (about 150x the memory traffic of the two gathers
used here), or bypassing its `sample` to index `state.experience` ourselves, at which point it only
contributes a ring index. Its item buffer returns whole episodes per sample, the same cost. It is
also not in the project's pinned stack. The ring logic here is a few lines; `chex` checks the shape
and dtype contracts at trace time as flashbax does.

Image envs (`make_image_buffer`, ours): per step the uint8 image *and* the simulator state it was
rendered from (SPEC section 1), per episode the task goal's image and state (by default the goal of a
non-relabelled sample is the episode's goal, not the waypoint chased at t, so no waypoint image is
stored; with a `step_goal_render` the state of the goal acted on at each step is stored, 24 B a
step for the point, and that goal's image is rendered from it when sampled, as the state buffer
keeps the conditioned goal). Relabelled goals are indices into the same
episode, so no image is stored twice; rewards and success use the states. The recent end of the
ring doubles as the VQ-VAE's buffer (`sample_recent`), so those images are not copied either.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import chex
import jax
import jax.numpy as jnp
from flax import struct

DEFAULT_CAPACITY = 2_500_000  # transitions (paper, Appendix D table)
DEFAULT_FUTURE_CAP = 150  # HER future steps (paper, Appendix D table)


@struct.dataclass
class BufferState:
    obs: jax.Array  # (n_episodes, H + 1, obs_size), o_0..o_H, in obs_dtype
    actions: jax.Array  # (n_episodes, H, action_size) float32
    goals: jax.Array  # (n_episodes, H, obs_size) goal conditioned on at step t, in obs_dtype
    insert_pos: jax.Array  # () int32, next episode slot to write
    size: jax.Array  # () int32, number of filled episode slots


@struct.dataclass
class Batch:
    obs: jax.Array  # (B, obs_size) o_t
    action: jax.Array  # (B, action_size) a_t
    next_obs: jax.Array  # (B, obs_size) o_{t+1}
    goal: jax.Array  # (B, obs_size) stored or relabelled goal
    reward: jax.Array  # (B,) float32, reward_fn(o_{t+1}, goal)


def _check_positive(name: str, value) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
        raise ValueError(f"{name} must be a positive int, got {value!r}")


@struct.dataclass
class Buffer:
    """Static description of a buffer; its methods are the pure buffer functions."""

    n_episodes: int = struct.field(pytree_node=False)
    horizon: int = struct.field(pytree_node=False)
    obs_size: int = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)
    obs_dtype: jnp.dtype = struct.field(pytree_node=False)

    @property
    def capacity(self) -> int:
        """Capacity in transitions actually held (n_episodes * horizon)."""
        return self.n_episodes * self.horizon

    def init(self) -> BufferState:
        """An empty buffer, all zeros."""
        n, h = self.n_episodes, self.horizon
        return BufferState(
            obs=jnp.zeros((n, h + 1, self.obs_size), self.obs_dtype),
            actions=jnp.zeros((n, h, self.action_size), jnp.float32),
            goals=jnp.zeros((n, h, self.obs_size), self.obs_dtype),
            insert_pos=jnp.zeros((), jnp.int32),
            size=jnp.zeros((), jnp.int32),
        )

    def add(self, state: BufferState, obs, actions, goals) -> BufferState:
        """Write a batch of E whole episodes at the ring position, overwriting the oldest.

        obs (E, H+1, obs_size), actions (E, H, action_size), goals (E, H, obs_size).
        """
        h = self.horizon
        if obs.ndim != 3:
            raise ValueError(f"obs must be (E, H+1, obs_size), got shape {obs.shape}")
        n_new = obs.shape[0]
        chex.assert_shape(obs, (n_new, h + 1, self.obs_size))
        chex.assert_shape(actions, (n_new, h, self.action_size))
        chex.assert_shape(goals, (n_new, h, self.obs_size))
        if n_new > self.n_episodes:
            raise ValueError(
                f"cannot add {n_new} episodes at once to a buffer of n_episodes={self.n_episodes}"
            )
        slots = (state.insert_pos + jnp.arange(n_new, dtype=jnp.int32)) % self.n_episodes
        return state.replace(
            obs=state.obs.at[slots].set(obs.astype(self.obs_dtype)),
            actions=state.actions.at[slots].set(actions.astype(jnp.float32)),
            goals=state.goals.at[slots].set(goals.astype(self.obs_dtype)),
            insert_pos=(state.insert_pos + n_new) % self.n_episodes,
            size=jnp.minimum(state.size + n_new, self.n_episodes),
        )

    def with_random_goals(self, state: BufferState, key, batch: Batch, share,
                          reward_fn: Callable) -> Batch:
        """``batch`` with the goal of each sample replaced, with probability ``share`` (may be
        traced), by an observation ``o[e, t]`` drawn uniformly over the filled episodes e and
        t in [0, H], and its reward recomputed, ``reward_fn(next_obs, goal)`` (module doc)."""
        on, ep, t = _random_goal_draws(key, batch.reward.shape[0], state.size, self.horizon,
                                       share)
        goal = jnp.where(on[:, None], state.obs[ep, t], batch.goal)
        return batch.replace(goal=goal,
                             reward=jnp.asarray(reward_fn(batch.next_obs, goal), jnp.float32))

    def sample_her(
        self,
        state: BufferState,
        key: jax.Array,
        batch_size: int,
        her_ratio,
        reward_fn: Callable,
        future_cap: int = DEFAULT_FUTURE_CAP,
        redraw_reached: int = 0,
    ) -> Batch:
        """Sample `batch_size` transitions uniformly over the filled ones, HER-relabelled.

        Episodes all have length H, so uniform over transitions = uniform episode in [0, size)
        times uniform t in [0, H). `her_ratio` may be a traced scalar. The buffer must hold at
        least one episode (sampling an empty buffer returns the zeros of slot 0).
        `redraw_reached` (static int >= 0): redraws of a relabelled goal the start already
        reaches (module doc).
        """
        return self.sample_her_with_indices(
            state, key, batch_size, her_ratio, reward_fn, future_cap, redraw_reached)[0]

    def sample_her_with_indices(self, state, key, batch_size, her_ratio, reward_fn,
                                future_cap: int = DEFAULT_FUTURE_CAP, redraw_reached: int = 0):
        """`sample_her`, also returning the draws: (batch, episode, t, future_t, relabelled)."""
        ep, t, future_t, relabel = _her_draws(key, batch_size, state.size, self.horizon,
                                              her_ratio, future_cap)
        future_t, relabel = _redraw_reached(
            key, redraw_reached, state.obs[ep, t], lambda time: state.obs[ep, time],
            reward_fn, t, future_t, relabel, self.horizon, future_cap)

        next_obs = state.obs[ep, t + 1]
        goal = jnp.where(relabel[:, None], state.obs[ep, future_t], state.goals[ep, t])
        reward = jnp.asarray(reward_fn(next_obs, goal), jnp.float32)
        chex.assert_shape(reward, (batch_size,))
        batch = Batch(obs=state.obs[ep, t], action=state.actions[ep, t], next_obs=next_obs,
                      goal=goal, reward=reward)
        return batch, ep, t, future_t, relabel


@struct.dataclass
class ImageBufferState:
    obs: jax.Array  # (n_episodes, H + 1, *image_shape) uint8 images o_0..o_H
    states: jax.Array  # (n_episodes, H + 1, state_size) float32, the states they show
    actions: jax.Array  # (n_episodes, H, action_size) float32
    goal: jax.Array  # (n_episodes, *image_shape) uint8 the episode's task goal image
    goal_state: jax.Array  # (n_episodes, state_size) float32 its state
    insert_pos: jax.Array  # () int32
    size: jax.Array  # () int32
    # (n_episodes, H, state_size) float32 the state of the goal acted on at each step, in a
    # buffer with ``step_goal_render``; else None (no leaf: the default state and its
    # checkpoints are as before)
    step_goal_state: jax.Array | None = None


@struct.dataclass
class ImageBatch(Batch):
    obs_state: jax.Array  # (B, state_size) state of o_t
    next_state: jax.Array  # (B, state_size) state of o_{t+1}
    goal_state: jax.Array  # (B, state_size) state of the goal image


@struct.dataclass
class ImageBuffer:
    """Episode ring of images plus their states; same sampling rule as `Buffer`."""

    n_episodes: int = struct.field(pytree_node=False)
    horizon: int = struct.field(pytree_node=False)
    image_shape: tuple = struct.field(pytree_node=False)
    state_size: int = struct.field(pytree_node=False)
    action_size: int = struct.field(pytree_node=False)
    # None: a non-relabelled sample's goal is the episode's task goal (image and state). A
    # renderer (states (B, s) -> images (B, *image)): each step's goal state is stored, and a
    # non-relabelled sample's goal is the one acted on at its step (with planning, the
    # waypoint), its image rendered from that state (config ``stored_goal: conditioned``)
    step_goal_render: Callable | None = struct.field(pytree_node=False, default=None)

    @property
    def obs_size(self) -> int:
        return math.prod(self.image_shape)

    @property
    def step_goals(self) -> bool:
        return self.step_goal_render is not None

    @property
    def capacity(self) -> int:
        return self.n_episodes * self.horizon

    def nbytes(self) -> int:
        """Device bytes of one buffer state."""
        n, h1, img = self.n_episodes, self.horizon + 1, self.obs_size
        step_goals = 4 * self.horizon * self.state_size if self.step_goals else 0
        return n * (h1 * (img + 4 * self.state_size) + 4 * (h1 - 1) * self.action_size
                    + img + 4 * self.state_size + step_goals) + 8

    def init(self) -> ImageBufferState:
        n, h = self.n_episodes, self.horizon
        return ImageBufferState(
            obs=jnp.zeros((n, h + 1) + self.image_shape, jnp.uint8),
            states=jnp.zeros((n, h + 1, self.state_size), jnp.float32),
            actions=jnp.zeros((n, h, self.action_size), jnp.float32),
            goal=jnp.zeros((n,) + self.image_shape, jnp.uint8),
            goal_state=jnp.zeros((n, self.state_size), jnp.float32),
            insert_pos=jnp.zeros((), jnp.int32), size=jnp.zeros((), jnp.int32),
            step_goal_state=(jnp.zeros((n, h, self.state_size), jnp.float32)
                             if self.step_goals else None))

    def add(self, state: ImageBufferState, obs, states, actions, goal,
            goal_state, step_goal_state=None) -> ImageBufferState:
        """Write E whole episodes: obs (E, H+1, *image), states (E, H+1, s), actions (E, H, a),
        goal (E, *image), goal_state (E, s); with ``step_goal_render``, step_goal_state
        (E, H, s), the state of the goal acted on at each step."""
        h, n_new = self.horizon, obs.shape[0]
        if (step_goal_state is not None) != self.step_goals:
            raise ValueError("step_goal_state: pass the (E, H, state_size) goal states exactly "
                             "when the buffer has a step_goal_render")
        if self.step_goals:
            chex.assert_shape(step_goal_state, (n_new, h, self.state_size))
        chex.assert_shape(obs, (n_new, h + 1) + self.image_shape)
        chex.assert_shape(states, (n_new, h + 1, self.state_size))
        chex.assert_shape(actions, (n_new, h, self.action_size))
        chex.assert_shape(goal, (n_new,) + self.image_shape)
        chex.assert_shape(goal_state, (n_new, self.state_size))
        if n_new > self.n_episodes:
            raise ValueError(
                f"cannot add {n_new} episodes at once to a buffer of n_episodes={self.n_episodes}")
        slots = (state.insert_pos + jnp.arange(n_new, dtype=jnp.int32)) % self.n_episodes
        return state.replace(
            obs=state.obs.at[slots].set(obs.astype(jnp.uint8)),
            states=state.states.at[slots].set(states.astype(jnp.float32)),
            actions=state.actions.at[slots].set(actions.astype(jnp.float32)),
            goal=state.goal.at[slots].set(goal.astype(jnp.uint8)),
            goal_state=state.goal_state.at[slots].set(goal_state.astype(jnp.float32)),
            insert_pos=(state.insert_pos + n_new) % self.n_episodes,
            size=jnp.minimum(state.size + n_new, self.n_episodes),
            step_goal_state=None if step_goal_state is None else
            state.step_goal_state.at[slots].set(step_goal_state.astype(jnp.float32)))

    def sample_her(self, state, key, batch_size, her_ratio, reward_fn,
                   future_cap: int = DEFAULT_FUTURE_CAP, redraw_reached: int = 0) -> ImageBatch:
        """As `Buffer.sample_her`; ``reward_fn(next_state, goal_state)`` reads the states."""
        return self.sample_her_with_indices(
            state, key, batch_size, her_ratio, reward_fn, future_cap, redraw_reached)[0]

    def sample_her_with_indices(self, state, key, batch_size, her_ratio, reward_fn,
                                future_cap: int = DEFAULT_FUTURE_CAP, redraw_reached: int = 0):
        ep, t, future_t, relabel = _her_draws(key, batch_size, state.size, self.horizon,
                                              her_ratio, future_cap)
        future_t, relabel = _redraw_reached(
            key, redraw_reached, state.states[ep, t], lambda time: state.states[ep, time],
            reward_fn, t, future_t, relabel, self.horizon, future_cap)
        pick = lambda rel, fut, own: jnp.where(
            rel.reshape(rel.shape + (1,) * (fut.ndim - 1)), fut, own)
        if self.step_goals:  # the goal acted on at t, its image rendered from its state
            own_state = state.step_goal_state[ep, t]
            own_goal = self.step_goal_render(own_state).astype(jnp.uint8)
        else:
            own_state, own_goal = state.goal_state[ep], state.goal[ep]
        goal = pick(relabel, state.obs[ep, future_t], own_goal)
        goal_state = pick(relabel, state.states[ep, future_t], own_state)
        next_state = state.states[ep, t + 1]
        reward = jnp.asarray(reward_fn(next_state, goal_state), jnp.float32)
        chex.assert_shape(reward, (batch_size,))
        batch = ImageBatch(obs=state.obs[ep, t], action=state.actions[ep, t],
                           next_obs=state.obs[ep, t + 1], goal=goal, reward=reward,
                           obs_state=state.states[ep, t], next_state=next_state,
                           goal_state=goal_state)
        return batch, ep, t, future_t, relabel

    def with_random_goals(self, state: ImageBufferState, key, batch: ImageBatch, share,
                          reward_fn: Callable) -> ImageBatch:
        """As `Buffer.with_random_goals`: the image ``o[e, t]`` and the state it shows;
        ``reward_fn(next_state, goal_state)``."""
        on, ep, t = _random_goal_draws(key, batch.reward.shape[0], state.size, self.horizon,
                                       share)
        goal = jnp.where(on[:, None, None, None], state.obs[ep, t], batch.goal)
        goal_state = jnp.where(on[:, None], state.states[ep, t], batch.goal_state)
        return batch.replace(goal=goal, goal_state=goal_state, reward=jnp.asarray(
            reward_fn(batch.next_state, goal_state), jnp.float32))

    def sample_recent(self, state: ImageBufferState, key, n: int, n_recent_episodes: int):
        """``n`` (image, state) pairs drawn uniformly from the ``n_recent_episodes`` episodes
        written last (the VQ buffer of image envs): ((n, *image), (n, state_size))."""
        k_ep, k_t = jax.random.split(key)
        span = jnp.maximum(jnp.minimum(state.size, n_recent_episodes), 1)
        back = jax.random.randint(k_ep, (n,), 0, span)
        ep = (state.insert_pos - 1 - back) % self.n_episodes
        t = jax.random.randint(k_t, (n,), 0, self.horizon + 1)
        return state.obs[ep, t], state.states[ep, t]


def _her_draws(key, batch_size, size, h, her_ratio, future_cap):
    """Episode, time, HER future time and relabel flag of each sample (see the module doc);
    both buffers sample through it, so it checks the static sizes for them."""
    _check_positive("batch_size", batch_size)
    _check_positive("future_cap", future_cap)
    key_ep, key_t, key_her, key_future = jax.random.split(key, 4)
    ep = jax.random.randint(key_ep, (batch_size,), 0, jnp.maximum(size, 1))
    t = jax.random.randint(key_t, (batch_size,), 0, h)
    future_t = _future_times(key_future, (batch_size,), t, h, future_cap)
    relabel = jax.random.uniform(key_her, (batch_size,)) < her_ratio
    return ep, t, future_t, relabel


def _random_goal_draws(key, batch_size, size, h, share):
    """Which samples get a random goal (probability ``share``) and its episode in [0, size) and
    time in [0, H]."""
    k_on, k_ep, k_t = jax.random.split(key, 3)
    on = jax.random.uniform(k_on, (batch_size,)) < share
    ep = jax.random.randint(k_ep, (batch_size,), 0, jnp.maximum(size, 1))
    t = jax.random.randint(k_t, (batch_size,), 0, h + 1)
    return on, ep, t


def _future_times(key, shape, t, h, future_cap):
    """HER future times t + 1 + floor(U * min(H - t, cap)), in [t + 1, min(H, t + cap)], for U
    of ``shape`` (leading axes broadcast against t); the minimum guards against U rounding up to
    1 in float32."""
    span = jnp.minimum(h - t, future_cap)
    u = jax.random.uniform(key, shape)
    return t + 1 + jnp.minimum(jnp.floor(u * span).astype(jnp.int32), span - 1)


def _redraw_reached(key, tries, start, lookup, reward_fn, t, future_t, relabel, h, future_cap):
    """Keep the first of ``future_t`` and ``tries`` fresh future times whose goal ``lookup(time)``
    the start does not reach; where all are reached, drop the relabel (module doc)."""
    if not isinstance(tries, int) or isinstance(tries, bool) or tries < 0:
        raise ValueError(f"redraw_reached must be an int >= 0, got {tries!r}")
    if tries == 0:
        return future_t, relabel
    batch = future_t.shape[0]
    # fold_in: a stream apart from _her_draws' split of the same key, whose draws stay as they are
    redraws = _future_times(jax.random.fold_in(key, 1), (tries, batch), t, h, future_cap)
    times = jnp.concatenate([future_t[None], redraws])
    goals = jax.vmap(lookup)(times)  # (1 + tries, B, d)
    starts = jnp.broadcast_to(start, goals.shape)
    reward = jnp.asarray(reward_fn(starts.reshape((-1,) + goals.shape[2:]),
                                   goals.reshape((-1,) + goals.shape[2:])), jnp.float32)
    unreached = reward.reshape(times.shape) < -0.5  # -1: not reached (0 reached)
    first = jnp.argmax(unreached, axis=0)
    chosen = jnp.take_along_axis(times, first[None], axis=0)[0]
    return chosen, relabel & jnp.any(unreached, axis=0)


def make_image_buffer(capacity: int, horizon: int, image_shape, state_size: int,
                      action_size: int, step_goal_render: Callable | None = None) -> ImageBuffer:
    """An image episode ring of ``capacity // horizon`` episodes (see the module doc);
    ``step_goal_render`` as `ImageBuffer`'s."""
    for name, value in (("capacity", capacity), ("horizon", horizon),
                        ("state_size", state_size), ("action_size", action_size)):
        _check_positive(name, value)
    image_shape = tuple(int(v) for v in image_shape)
    if len(image_shape) != 3 or min(image_shape) <= 0:
        raise ValueError(f"image_shape must be (H, W, C) of positive ints, got {image_shape}")
    if capacity < horizon:
        raise ValueError(f"capacity={capacity} must hold at least one episode of horizon={horizon}")
    return ImageBuffer(n_episodes=capacity // horizon, horizon=horizon, image_shape=image_shape,
                       state_size=state_size, action_size=action_size,
                       step_goal_render=step_goal_render)


def make_buffer(
    capacity: int = DEFAULT_CAPACITY,
    horizon: int = 150,
    obs_size: int = 6,
    action_size: int = 2,
    obs_dtype=jnp.float32,
) -> Buffer:
    """Build a buffer of `capacity // horizon` episodes of `horizon` steps.

    Raises ValueError when a size is not a positive int or capacity < horizon.
    """
    for name, value in (("capacity", capacity), ("horizon", horizon), ("obs_size", obs_size),
                        ("action_size", action_size)):
        _check_positive(name, value)
    if capacity < horizon:
        raise ValueError(f"capacity={capacity} must hold at least one episode of horizon={horizon}")
    return Buffer(n_episodes=capacity // horizon, horizon=horizon, obs_size=obs_size,
                  action_size=action_size, obs_dtype=jnp.dtype(obs_dtype))
