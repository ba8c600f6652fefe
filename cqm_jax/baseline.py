"""The plain HER baseline: final goal only, no curriculum (paper Fig. 9, "without curriculum").

One iteration (paper Algorithm 1 with the curriculum lines removed), for E parallel envs:
1. reset each env with a final goal drawn by the env (or the goals handed in);
2. roll out H = env.horizon steps in a `lax.scan`, acting on `pi(o_t, g_t)` where `g_t` comes from a
   per-step goal-selection callback (default: the env's goal; the CQM trainer passes its waypoint
   follower); the first `random_iterations` iterations (20, the paper's initial random rollouts:
   one episode per env per iteration) act uniformly at random;
3. store the E episodes in the replay buffer;
4. `updates_per_iter` gradient steps in a `lax.scan`, each on an agent batch (HER ratio
   `hparams["her_ratio"]`, 0.8) and a graph-critic batch (`hparams["graph_her_ratio"]`, 1.0;
   where hparams hold ``graph_random_goals``, that share of its goals drawn from any episode,
   `Buffer.with_random_goals`).

The pieces (`rollout`, `update_steps`, `iteration`, `evaluate`) are methods of `Baseline` so that the
CQM trainer can call them with its own goals: `rollout` takes reset goals or ready env states
(`init_state`) and a per-step goal callback (waypoints); `update_steps` is the gradient loop alone.

Metrics of an episode (against the env's task goal `state.goal`, i.e. the final goal here):
`success` = the last observation o_H reaches the goal (env.goal_reached), `success_any` = some
o_1..o_H reaches it, `final_distance` = x-y distance from o_H to the goal; each is the mean over
the E envs. `evaluate` reports the same for the deterministic policy (no noise, no random actions).

Image envs (an env with ``render_state``, e.g. PointNMaze-Viz): the policy reads the images
(``state.obs``, ``state.goal``), the success test and the metrics the states they show
(``state.state_obs``, ``state.goal_state``); the rollout keeps both and the buffer is an
``ImageBuffer`` (episodes stored with their task goal, see ``cqm_jax.buffer``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from cqm_jax.agents import Agent, AgentState, default_agent_hparams
from cqm_jax.buffer import DEFAULT_FUTURE_CAP, Buffer, BufferState

# Update metrics that exist only on actor steps: averaged over those steps only.
_ACTOR_METRICS = ("actor_loss", "alpha_loss", "entropy")


def default_baseline_hparams(kind: str) -> dict:
    """Agent hparams plus the two HER ratios (paper Appendix D table: 0.8 and 1.0)."""
    return {**default_agent_hparams(kind), "her_ratio": jnp.float32(0.8),
            "graph_her_ratio": jnp.float32(1.0)}


@struct.dataclass
class BaselineState:
    agent: AgentState
    buffer: BufferState
    key: jax.Array  # PRNG key of this run
    iteration: jax.Array  # () int32, iterations (rollouts of all E envs) done
    env_steps: jax.Array  # () int32, env steps collected over all envs


def is_image_env(env) -> bool:
    """Image observations whose success test reads the states they were rendered from."""
    return hasattr(env, "render_state")


@struct.dataclass
class Rollout:
    obs: jax.Array  # (E, H + 1, obs_size) o_0..o_H (images: (E, H + 1, *image_shape) uint8)
    actions: jax.Array  # (E, H, action_size)
    goals: Any  # (E, H, obs_size) goal the agent was conditioned on at each step (images: the
    # (E, H, state_size) states of those goals)
    task_goal: jax.Array  # (E, obs_size) the env's goal (set at reset)
    reached: jax.Array  # (E, H) bool, o_{t+1} reaches task_goal
    goal_carry: Any  # final carry of the goal callback
    states: Any = None  # images: (E, H + 1, state_size) the states of obs; else None
    task_goal_state: Any = None  # images: (E, state_size) the state of task_goal; else None

    def test_obs(self):
        """What the success test reads: the states for image envs, else the observations."""
        return self.obs if self.states is None else self.states

    def test_goal(self):
        return self.task_goal if self.task_goal_state is None else self.task_goal_state


@dataclasses.dataclass(frozen=True, eq=False)
class Baseline:
    """Static pieces of the loop; build with `make_baseline`. All methods are pure."""

    env: Any
    agent: Agent
    buffer: Buffer
    num_envs: int
    updates_per_iter: int
    batch_size: int
    random_iterations: int
    future_cap: int
    redraw_reached: int = 0  # agent batch only (buffer module doc); the graph critic's keeps 0

    def init(self, key: jax.Array) -> BaselineState:
        k_agent, k_run = jax.random.split(key)
        return BaselineState(agent=self.agent.init(k_agent), buffer=self.buffer.init(),
                             key=k_run, iteration=jnp.zeros((), jnp.int32),
                             env_steps=jnp.zeros((), jnp.int32))

    def rollout(self, agent_state: AgentState, key, hparams: dict, random_actions=False,
                reset_goals=None, goal_fn: Callable | None = None, goal_carry=None,
                explore: bool | jax.Array = True, init_state=None) -> Rollout:
        """Roll out E fresh episodes of env.horizon steps in one `lax.scan`.

        E is the batch of ``init_state`` when given, else of ``reset_goals``, else `num_envs`.
        random_actions: bool scalar (may be traced), or a (E,) bool array for a choice per env:
        act uniformly in [low, high] instead of with the agent.
        reset_goals: (E, obs_size) goals handed to env.reset, or None for the env's final goals.
        goal_fn(carry, obs (E, obs), task_goal (E, obs), t) -> (carry, goal (E, obs)) picks the
        goal to act on at step t (default: the task goal), starting from `goal_carry`. For image
        envs ``obs`` is the state (what the success test reads), ``task_goal`` the goal image
        and the returned goal an image, or a pair (images, their states (E, state_size)); for
        a bare image the rollout's ``goals`` record the task goal's state.
        explore: a Python bool (static): exploration noise of agent.act for every env; or a
        (E,) bool array: per env, the exploring action where True and the deterministic one
        where False (agent.act is then called both ways and one is selected per env; the CQM
        trainer runs its training and evaluation episodes as one rollout so).
        init_state: batched env states to start from instead of resetting (the CQM trainer
        resets first, to pick goals from o_0, then hands the states in).
        ``hparams["explore_after_reach"]`` (optional, traced, in [0, 1]; ours, session 47):
        each exploring env, with that probability drawn once per episode, acts uniformly at
        random from the step after it first reaches its task goal to the episode's end
        (Go-Explore's "return, then explore"). Absent or 0: the agent acts throughout, as the
        paper's agent does; the other draws are the same either way, so at 0 the rollout is
        that of a dict without it.
        """
        env = self.env
        if init_state is not None:
            n = init_state.obs.shape[0]
        elif reset_goals is not None:
            n = reset_goals.shape[0]
        else:
            n = self.num_envs
        per_env_explore = jnp.ndim(explore) > 0
        if per_env_explore:
            explore = jnp.asarray(explore, bool)
            if explore.shape != (n,):
                raise ValueError(f"explore: a bool or a ({n},) bool array, got shape "
                                 f"{explore.shape}")
        random_actions = jnp.asarray(random_actions, bool)
        if random_actions.shape not in ((), (n,)):
            raise ValueError(f"random_actions: a scalar or a ({n},) array, got shape "
                             f"{random_actions.shape}")
        if random_actions.ndim == 1:
            random_actions = random_actions[:, None]
        key_reset, key_steps = jax.random.split(key)
        reset_keys = jax.random.split(key_reset, n)
        if init_state is not None:
            env_state = init_state
        elif reset_goals is None:
            env_state = jax.vmap(lambda k: env.reset(k))(reset_keys)
        else:
            env_state = jax.vmap(env.reset)(reset_keys, reset_goals)
        if goal_fn is None:
            goal_fn = lambda carry, obs, task_goal, t: (carry, task_goal)
        low = jnp.asarray(env.action_low, jnp.float32)
        high = jnp.asarray(env.action_high, jnp.float32)
        image = is_image_env(env)
        test_obs = (lambda s: s.state_obs) if image else (lambda s: s.obs)
        test_goal = (lambda s: s.goal_state) if image else (lambda s: s.goal)

        after = hparams.get("explore_after_reach")
        if after is None:
            explore_after = jnp.zeros((n,), bool)
        else:  # a draw of its own, so the rollout's other keys do not move
            explore_after = (jax.random.uniform(jax.random.fold_in(key, 7), (n,))
                             < jnp.asarray(after, jnp.float32))
            explore_after = explore_after & jnp.broadcast_to(jnp.asarray(explore, bool), (n,))
        hit0 = jnp.zeros((n,), bool)  # the task goal reached at some earlier step

        def _step(carry, xs):
            (state, hit), g_carry = carry
            t, step_key = xs
            k_act, k_rand = jax.random.split(step_key)
            g_carry, goal = goal_fn(g_carry, test_obs(state), state.goal, t)
            goal_record = goal
            if image:
                goal, goal_record = goal if isinstance(goal, tuple) else (goal, state.goal_state)
            if per_env_explore:
                act = lambda e: self.agent.act(agent_state, state.obs, goal, k_act, hparams, e)
                action = jnp.where(explore[:, None], act(True), act(False))
            else:
                action = self.agent.act(agent_state, state.obs, goal, k_act, hparams, explore)
            rand = jax.random.uniform(k_rand, action.shape, minval=low, maxval=high)
            action = jnp.where(random_actions | (explore_after & hit)[:, None], rand, action)
            next_state = jax.vmap(env.step)(state, action)
            reached = env.goal_reached(test_obs(next_state), test_goal(next_state))
            out = (state.obs, action, goal_record, reached, test_obs(state) if image else None)
            return ((next_state, hit | reached), g_carry), out

        h = env.horizon
        xs = (jnp.arange(h, dtype=jnp.int32), jax.random.split(key_steps, h))
        ((last, _), goal_carry), (obs, actions, goals, reached, states) = jax.lax.scan(
            _step, ((env_state, hit0), goal_carry), xs)
        obs = jnp.concatenate([obs, last.obs[None]], axis=0)
        time_major_to_env = lambda x: None if x is None else jnp.swapaxes(x, 0, 1)
        if image:
            states = jnp.concatenate([states, last.state_obs[None]], axis=0)
        return Rollout(obs=time_major_to_env(obs), actions=time_major_to_env(actions),
                       goals=time_major_to_env(goals), task_goal=env_state.goal,
                       reached=time_major_to_env(reached), goal_carry=goal_carry,
                       states=time_major_to_env(states),
                       task_goal_state=env_state.goal_state if image else None)

    def store(self, buffer_state, ro: Rollout):
        """Add a rollout's episodes to the replay buffer (images with their states)."""
        if ro.states is None:
            return self.buffer.add(buffer_state, ro.obs, ro.actions, ro.goals)
        return self.buffer.add(buffer_state, ro.obs, ro.states, ro.actions, ro.task_goal,
                               ro.task_goal_state,
                               ro.goals if self.buffer.step_goals else None)

    def episode_metrics(self, ro: Rollout, prefix: str = "") -> dict:
        """success (at o_H), success_any (some o_t, t >= 1), final_distance (x-y at o_H).

        Beside them the stay-put baseline: ``start_success``, the share of episodes whose goal
        the start o_0 already reaches (what an agent that never moves scores), and
        ``start_distance``, the mean x-y distance from o_0 to the goal (to read
        ``final_distance`` against)."""
        obs, goal = ro.test_obs(), ro.test_goal()
        dist = jnp.linalg.norm(self.env.xy(obs[:, -1]) - self.env.xy(goal), axis=-1)
        start_dist = jnp.linalg.norm(self.env.xy(obs[:, 0]) - self.env.xy(goal), axis=-1)
        at_start = self.env.goal_reached(obs[:, 0], goal).astype(jnp.float32)
        return {prefix + "success": jnp.mean(ro.reached[:, -1].astype(jnp.float32)),
                prefix + "success_any": jnp.mean(jnp.any(ro.reached, 1).astype(jnp.float32)),
                prefix + "final_distance": jnp.mean(dist),
                prefix + "start_success": jnp.mean(at_start),
                prefix + "start_distance": jnp.mean(start_dist)}

    def update_steps(self, agent_state: AgentState, buffer_state: BufferState, key, hparams: dict,
                     n_updates: int, batch_size: int, first_step: jax.Array | None = None,
                     schedule: str = "cond"):
        """`n_updates` (static) agent updates in a `lax.scan`, each on two fresh HER batches.

        ``first_step``: an unbatched update count equal to ``agent_state.step`` (e.g. iteration
        * n_updates when every iteration makes n_updates); under ``vmap`` it keeps the actor and
        target schedules real branches (see ``agents.update``).
        ``schedule``: ``"cond"`` decides each step's actor update with a ``lax.cond``;
        ``"unrolled"`` scans blocks of ``actor_every`` updates whose first one updates the actor
        (fixed at trace time, no cond; the Polyak step is a select). It needs ``first_step`` a
        multiple of ``actor_every`` (true when every call makes the same ``n_updates``) and
        ``n_updates`` divisible by ``actor_every``; otherwise it falls back to ``"cond"``. Both
        give the same updates.

        Returns (agent_state, metrics averaged over the steps; actor-only metrics over the
        actor steps only).
        """
        for name, value in (("n_updates", n_updates), ("batch_size", batch_size)):
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        missing = sorted({"her_ratio", "graph_her_ratio"} - set(hparams))
        if missing:
            raise ValueError(f"hparams lack {missing} (see default_baseline_hparams)")
        if schedule not in ("cond", "unrolled"):
            raise ValueError(f"schedule must be 'cond' or 'unrolled', got {schedule!r}")
        reward_fn = self.env.reward
        every = self.agent.actor_every

        def _step(state, step_key, i, static_actor=None):
            k_batch, k_graph, k_update = jax.random.split(step_key, 3)
            batch = self.buffer.sample_her(buffer_state, k_batch, batch_size,
                                           hparams["her_ratio"], reward_fn, self.future_cap,
                                           self.redraw_reached)
            graph_batch = self.buffer.sample_her(buffer_state, k_graph, batch_size,
                                                 hparams["graph_her_ratio"], reward_fn,
                                                 self.future_cap)
            if "graph_random_goals" in hparams:  # a share of goals from any episode
                graph_batch = self.buffer.with_random_goals(
                    buffer_state, jax.random.fold_in(k_graph, 2), graph_batch,
                    hparams["graph_random_goals"], reward_fn)
            sched = None if first_step is None else first_step + i
            return self.agent.update(state, batch, graph_batch, k_update, hparams, sched,
                                     static_actor=static_actor)

        keys, idx = jax.random.split(key, n_updates), jnp.arange(n_updates)
        if schedule == "unrolled" and first_step is not None and n_updates % every == 0:
            def _block(state, xs):
                mets = []
                for j in range(every):
                    state, met = _step(state, xs[0][j], xs[1][j], static_actor=(j == 0))
                    mets.append(met)
                return state, jax.tree.map(lambda *v: jnp.stack(v), *mets)

            blocks = lambda x: x.reshape((n_updates // every, every) + x.shape[1:])
            agent_state, per_block = jax.lax.scan(_block, agent_state, (blocks(keys), blocks(idx)))
            per_step = jax.tree.map(lambda v: v.reshape((n_updates,) + v.shape[2:]), per_block)
        else:
            agent_state, per_step = jax.lax.scan(
                lambda s, xs: _step(s, *xs), agent_state, (keys, idx))
        n_actor = jnp.maximum(jnp.sum(per_step["actor_updated"]), 1.0)
        metrics = {name: (jnp.sum(v) / n_actor if name in _ACTOR_METRICS else jnp.mean(v))
                   for name, v in per_step.items()}
        return agent_state, metrics

    def iteration(self, state: BaselineState, hparams: dict):
        """Roll out, store, update: one pure step of the loop; returns (state, metrics)."""
        key, k_roll, k_update = jax.random.split(state.key, 3)
        random_phase = state.iteration < self.random_iterations
        ro = self.rollout(state.agent, k_roll, hparams, random_actions=random_phase)
        buffer_state = self.store(state.buffer, ro)
        agent_state = self.agent.observe(state.agent, ro.obs, hparams)  # norm_from_rollouts
        agent_state, update_metrics = self.update_steps(
            agent_state, buffer_state, k_update, hparams, self.updates_per_iter, self.batch_size)
        env_steps = state.env_steps + self.num_envs * self.env.horizon
        metrics = {**self.episode_metrics(ro), **update_metrics,
                   "random_phase": random_phase.astype(jnp.float32), "env_steps": env_steps}
        return state.replace(agent=agent_state, buffer=buffer_state, key=key,
                             iteration=state.iteration + 1, env_steps=env_steps), metrics

    def run(self, state: BaselineState, hparams: dict, n_iterations: int):
        """`n_iterations` (static) iterations in one `lax.scan`; metrics stacked per iteration."""
        return jax.lax.scan(lambda s, _: self.iteration(s, hparams), state, None,
                            length=n_iterations)

    def evaluate(self, agent_state: AgentState, key, hparams: dict) -> dict:
        """num_envs episodes of the deterministic policy on final goals: eval_* metrics."""
        ro = self.rollout(agent_state, key, hparams, random_actions=False, explore=False)
        return self.episode_metrics(ro, prefix="eval_")


def make_baseline(env, agent: Agent, buffer: Buffer, num_envs: int, updates_per_iter: int,
                  batch_size: int, random_iterations: int = 20,
                  future_cap: int = DEFAULT_FUTURE_CAP, redraw_reached: int = 0) -> Baseline:
    """Bind env, agent and buffer into the baseline loop; validates sizes on the host.

    Raises ValueError naming the field when a count is not a positive int (random_iterations
    may be 0) or when buffer and env/agent disagree on horizon or sizes.
    """
    for name, value in (("num_envs", num_envs), ("updates_per_iter", updates_per_iter),
                        ("batch_size", batch_size), ("future_cap", future_cap)):
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    for name, value in (("random_iterations", random_iterations),
                        ("redraw_reached", redraw_reached)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise ValueError(f"{name} must be an int >= 0, got {value!r}")
    checks = (("buffer.horizon", buffer.horizon, "env.horizon", env.horizon),
              ("buffer.obs_size", buffer.obs_size, "env.observation_size", env.observation_size),
              ("buffer.action_size", buffer.action_size, "env.action_size", env.action_size),
              ("agent.obs_size", agent.obs_size, "env.observation_size", env.observation_size),
              ("agent.action_size", agent.action_size, "env.action_size", env.action_size))
    for name_a, a, name_b, b in checks:
        if a != b:
            raise ValueError(f"{name_a}={a} does not match {name_b}={b}")
    if num_envs > buffer.n_episodes:
        raise ValueError(f"num_envs={num_envs} exceeds buffer.n_episodes={buffer.n_episodes}")
    return Baseline(env=env, agent=agent, buffer=buffer, num_envs=num_envs,
                    updates_per_iter=updates_per_iter, batch_size=batch_size,
                    random_iterations=random_iterations, future_cap=future_cap,
                    redraw_reached=redraw_reached)


__all__ = ["Baseline", "BaselineState", "Rollout", "default_baseline_hparams", "make_baseline"]
