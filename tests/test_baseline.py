"""The plain HER baseline loop: contracts on a toy env, a learning check on a user maze."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from cqm_jax.agents import make_agent
from cqm_jax.baseline import default_baseline_hparams, make_baseline
from cqm_jax.buffer import make_buffer

from compile_opts import FULL_OPT


@struct.dataclass
class ToyState:
    obs: jax.Array  # (2,) x, y
    reward: jax.Array
    done: jax.Array
    goal: jax.Array  # (2,)
    t: jax.Array
    info: dict = struct.field(default_factory=dict)


class ToyPointEnv:
    """A 2-D point with the envs_mjx interface: x += 0.5 a, clipped to the box [-3, 3]^2."""

    observation_size, action_size, horizon, goal_radius = 2, 2, 8, 0.5
    action_low = np.array([-1.0, -1.0], np.float32)
    action_high = np.array([1.0, 1.0], np.float32)
    final_goals = np.array([[2.0, 0.0], [0.0, 2.0]], np.float32)

    @staticmethod
    def xy(obs):
        return obs[..., :2]

    def goal_reached(self, achieved, goal):
        return jnp.linalg.norm(self.xy(achieved) - self.xy(goal), axis=-1) <= self.goal_radius

    def reward(self, achieved, goal):
        return self.goal_reached(achieved, goal).astype(jnp.float32) - 1.0

    def reset(self, key, goal=None):
        k_pos, k_goal = jax.random.split(key)
        if goal is None:
            goal = jnp.asarray(self.final_goals)[jax.random.randint(k_goal, (), 0, 2)]
        obs = jax.random.uniform(k_pos, (2,), minval=-0.1, maxval=0.1)
        return ToyState(obs=obs, reward=self.reward(obs, goal), done=jnp.float32(0), goal=goal,
                        t=jnp.int32(0))

    def step(self, state, action):
        obs = jnp.clip(state.obs + 0.5 * jnp.clip(action, -1, 1), -3.0, 3.0)
        t = state.t + 1
        return state.replace(obs=obs, reward=self.reward(obs, state.goal), t=t,
                             done=(t >= self.horizon).astype(jnp.float32))


E = 4


def toy_baseline(**kw):
    env = ToyPointEnv()
    agent = make_agent("td3", 2, 2, env.action_low, env.action_high, hidden=(16, 16))
    buffer = make_buffer(10 * env.horizon, env.horizon, 2, 2)
    args = {"num_envs": E, "updates_per_iter": 3, "batch_size": 32, "random_iterations": 2}
    return make_baseline(env, agent, buffer, **{**args, **kw})


def test_bad_arguments_raise_value_error_naming_field():
    for field, value in (("num_envs", 0), ("batch_size", 0), ("updates_per_iter", -1),
                         ("random_iterations", -1)):
        with pytest.raises(ValueError, match=field):
            toy_baseline(**{field: value})
    env = ToyPointEnv()
    agent = make_agent("td3", 2, 2, env.action_low, env.action_high, hidden=(16, 16))
    with pytest.raises(ValueError, match="buffer.horizon"):
        make_baseline(env, agent, make_buffer(100, 10, 2, 2), num_envs=2, updates_per_iter=1,
                      batch_size=8)
    with pytest.raises(ValueError, match="num_envs"):
        make_baseline(env, agent, make_buffer(16, 8, 2, 2), num_envs=3, updates_per_iter=1,
                      batch_size=8)
    bl = toy_baseline()
    state = bl.init(jax.random.PRNGKey(0))
    no_her = {k: v for k, v in default_baseline_hparams("td3").items() if k != "her_ratio"}
    with pytest.raises(ValueError, match="her_ratio"):
        bl.update_steps(state.agent, state.buffer, jax.random.PRNGKey(0), no_her, 1, 8)
    with pytest.raises(ValueError, match="batch_size"):
        bl.update_steps(state.agent, state.buffer, jax.random.PRNGKey(0),
                        default_baseline_hparams("td3"), 1, 0)


def test_rollout_follows_goal_callback_and_reset_goals():
    bl, env = toy_baseline(), ToyPointEnv()
    state = jax.jit(bl.init)(jax.random.PRNGKey(0))
    hp = default_baseline_hparams("td3")
    task = jnp.tile(jnp.array([[1.0, 1.0]]), (E, 1))

    def goal_fn(carry, obs, task_goal, t):
        # A waypoint-like rule: act on (-1, 0) for the first 3 steps, then on the task goal.
        goal = jnp.where(t < 3, jnp.array([-1.0, 0.0]), task_goal)
        return carry + 1, goal

    ro = jax.jit(lambda a, k: bl.rollout(a, k, hp, reset_goals=task, goal_fn=goal_fn,
                                         goal_carry=jnp.zeros(E, jnp.int32)))(
        state.agent, jax.random.PRNGKey(1))
    h = env.horizon
    assert ro.obs.shape == (E, h + 1, 2) and ro.actions.shape == (E, h, 2)
    np.testing.assert_array_equal(ro.goals[:, :3], np.broadcast_to([-1.0, 0.0], (E, 3, 2)))
    np.testing.assert_array_equal(ro.goals[:, 3:], np.broadcast_to(task[:, None], (E, h - 3, 2)))
    np.testing.assert_array_equal(ro.task_goal, task)
    np.testing.assert_array_equal(ro.goal_carry, np.full(E, h))
    # Stored obs chain through the env's own step with the stored actions.
    np.testing.assert_allclose(ro.obs[:, 1:], np.clip(ro.obs[:, :-1] + 0.5 * ro.actions, -3, 3),
                               atol=1e-6)
    reached = np.linalg.norm(ro.obs[:, 1:] - np.asarray(task)[:, None], axis=-1) <= 0.5
    np.testing.assert_array_equal(ro.reached, reached)
    m = bl.episode_metrics(ro)
    np.testing.assert_allclose(m["success"], reached[:, -1].mean())
    np.testing.assert_allclose(m["success_any"], reached.any(1).mean())
    np.testing.assert_allclose(
        m["final_distance"], np.linalg.norm(ro.obs[:, -1] - np.asarray(task), axis=-1).mean(),
        rtol=1e-6)
    start_d = np.linalg.norm(ro.obs[:, 0] - np.asarray(task), axis=-1)
    np.testing.assert_allclose(m["start_distance"], start_d.mean(), rtol=1e-6)
    np.testing.assert_allclose(m["start_success"], (start_d <= 0.5).mean())


def test_iteration_random_phase_buffer_and_single_trace():
    bl = toy_baseline()
    hp = default_baseline_hparams("td3")
    chex.clear_trace_counter()
    iteration = jax.jit(chex.assert_max_traces(bl.iteration, n=1))
    state = jax.jit(bl.init)(jax.random.PRNGKey(0))
    phases, sizes = [], []
    for i in range(4):
        hp = dict(hp, her_ratio=jnp.float32(0.8 - 0.1 * i))  # traced values: no retrace
        state, m = iteration(state, hp)
        phases.append(float(m["random_phase"]))
        sizes.append(int(state.buffer.size))
        assert set(m) >= {"success", "success_any", "final_distance", "critic_loss",
                          "graph_critic_loss", "actor_loss", "env_steps"}
        assert all(np.isfinite(float(v)) for v in m.values())
    assert phases == [1.0, 1.0, 0.0, 0.0]
    assert sizes == [4, 8, 10, 10] and int(state.buffer.insert_pos) == 6
    assert int(state.env_steps) == 4 * E * ToyPointEnv.horizon and int(state.agent.step) == 12


def test_random_phase_actions_are_uniform_not_the_policy():
    bl = toy_baseline()
    state = jax.jit(bl.init)(jax.random.PRNGKey(0))
    hp = dict(default_baseline_hparams("td3"), expl_noise=jnp.float32(0.0),
              random_eps=jnp.float32(0.0))
    roll = jax.jit(lambda r: bl.rollout(state.agent, jax.random.PRNGKey(1), hp, random_actions=r))
    policy, rand = roll(jnp.bool_(False)), roll(jnp.bool_(True))
    greedy = bl.agent.act(state.agent, policy.obs[:, :-1], policy.goals, None, hp, False)
    np.testing.assert_allclose(policy.actions, greedy, atol=1e-6)
    spread = np.asarray(rand.actions).reshape(-1, 2)
    assert spread.std(0).min() > 0.4 and np.abs(spread).max() <= 1.0


def test_per_env_explore_and_random_masks_select_per_env():
    """explore / random_actions as (batch,) masks (the CQM trainer's training + evaluation envs
    in one rollout): each env acts as in the rollout with that scalar setting (same keys), and
    the batch is that of init_state (2 E here, not num_envs)."""
    bl = toy_baseline()
    state = jax.jit(bl.init)(jax.random.PRNGKey(0))
    hp = default_baseline_hparams("td3")
    init = jax.vmap(bl.env.reset)(jax.random.split(jax.random.PRNGKey(2), 2 * E))
    roll = jax.jit(lambda r, e: bl.rollout(state.agent, jax.random.PRNGKey(1), hp,
                                           random_actions=r, explore=e, init_state=init))
    explore = np.array([True, False, False, True, True, False, True, False])
    rand = np.array([False, False, False, False, True, True, False, False])
    mixed = roll(jnp.asarray(rand), jnp.asarray(explore))
    det = jax.jit(lambda: bl.rollout(state.agent, jax.random.PRNGKey(1), hp, explore=False,
                                     init_state=init))()
    expl = jax.jit(lambda: bl.rollout(state.agent, jax.random.PRNGKey(1), hp, explore=True,
                                      init_state=init))()
    uniform = jax.jit(lambda: bl.rollout(state.agent, jax.random.PRNGKey(1), hp,
                                         random_actions=True, explore=False, init_state=init))()
    assert mixed.actions.shape == (2 * E, ToyPointEnv.horizon, 2)
    a = np.asarray(mixed.actions)
    plain, noisy = ~explore & ~rand, explore & ~rand
    np.testing.assert_array_equal(a[plain], np.asarray(det.actions)[plain])
    np.testing.assert_array_equal(a[noisy], np.asarray(expl.actions)[noisy])
    np.testing.assert_array_equal(a[rand], np.asarray(uniform.actions)[rand])
    # exploration and random actions are not the deterministic policy at the states visited
    greedy = np.asarray(bl.agent.act(state.agent, mixed.obs[:, :-1], mixed.goals, None, hp,
                                     False))
    np.testing.assert_allclose(a[plain], greedy[plain], atol=1e-6)
    for mask in (noisy, rand):
        assert np.abs(a[mask] - greedy[mask]).min(axis=-1).mean() > 0.05
    with pytest.raises(ValueError, match="explore"):
        bl.rollout(state.agent, jax.random.PRNGKey(1), hp, explore=jnp.ones(E, bool),
                   init_state=init)


def test_seeds_under_vmap_run_independently():
    bl = toy_baseline()
    hp = default_baseline_hparams("td3")
    run = jax.jit(jax.vmap(lambda k: bl.run(bl.init(k), hp, 3)))
    states, m = run(jax.random.split(jax.random.PRNGKey(0), 3))
    assert m["critic_loss"].shape == (3, 3)
    obs = np.asarray(states.buffer.obs)
    assert not np.allclose(obs[0], obs[1]) and not np.allclose(obs[1], obs[2])
    kernels = np.asarray(states.agent.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"])
    assert not np.allclose(kernels[0], kernels[1])


# ---- learning check on a user grid (envs_mjx) ----------------------------------------------------
OPEN_GRID = ["BBBBB", "B.G.B", "B.R.B", "B...B", "BBBBB"]  # goal 4 units from the start


def learn_open_maze(kind, n_iterations, seed=0, eval_keys=(100, 101)):
    """TD3/SAC + HER on the open 3x3 maze: eval metrics of the deterministic policy before and
    after training (each over 2 x 16 episodes), plus the last training episodes' success.

    Budget: 16 envs x 50 steps per iteration and one update per env step (800, as the paper),
    batch 256, (64, 64) nets.
    Deviation from the paper's settings, for CPU minutes: Polyak tau 0.05 (not 0.005) every 10
    steps, and 2 (not 20) initial random iterations.
    """
    envs_mjx = pytest.importorskip("envs_mjx")
    env = envs_mjx.make_maze_env(OPEN_GRID, agent="point", horizon=50, goal_radius=0.5)
    agent = make_agent(kind, env.observation_size, env.action_size, env.action_low,
                       env.action_high, hidden=(64, 64))
    buffer = make_buffer(16 * 50 * n_iterations, env.horizon, env.observation_size,
                         env.action_size)
    bl = make_baseline(env, agent, buffer, num_envs=16, updates_per_iter=800, batch_size=256,
                       random_iterations=2)
    hp = dict(default_baseline_hparams(kind), tau=jnp.float32(0.05))
    initial = jax.jit(bl.init)(jax.random.PRNGKey(seed))
    state, metrics = jax.jit(lambda s: bl.run(s, hp, n_iterations),
                             compiler_options=FULL_OPT)(initial)
    evaluate = jax.jit(bl.evaluate)

    def mean_eval(agent_state):
        evals = [evaluate(agent_state, jax.random.PRNGKey(k), hp) for k in eval_keys]
        return {k: float(np.mean([e[k] for e in evals])) for k in evals[0]}

    return {"before": mean_eval(initial.agent), "after": mean_eval(state.agent),
            "train_success_last5": float(np.mean(metrics["success"][-5:])),
            "env_steps": int(state.env_steps)}


# Slow run only (session 51): 40 s alone on this 2-core CPU, 117 s of the default run's two
# workers, its longest test. It is one seed at 40 iterations (of seeds 0-3 there, seed 1 ends
# at 0.56, under the 0.75 bar); test_her_learns_open_maze_reliably below is the 3-seed TD3 and
# SAC version. The default run's learning checks are test_agents' probe chains (analytic Q and
# temporal distance, TD3 and SAC, float32 and bfloat16).
@pytest.mark.slow
def test_td3_her_learns_open_maze():
    result = learn_open_maze("td3", 40)  # 32,000 env steps and updates
    print("open maze TD3:", result)
    assert result["before"]["eval_success"] <= 0.2
    assert result["after"]["eval_success"] >= 0.75
    assert result["after"]["eval_final_distance"] < 0.75


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_her_learns_open_maze_reliably(kind):
    for seed in (1, 2, 3):
        result = learn_open_maze(kind, 80, seed=seed)  # 64,000 env steps
        print(f"open maze {kind} seed {seed}:", result)
        assert result["after"]["eval_success"] >= 0.8


def test_unrolled_schedule_gives_the_cond_schedules_updates():
    """schedule='unrolled' (actor fixed at trace time, Polyak as a select) makes the same updates
    as the per-step lax.cond, from a start that is not the first step; a bad name is an error."""
    kind = "td3"
    env = ToyPointEnv()
    agent = make_agent(kind, 2, 2, env.action_low, env.action_high, hidden=(16, 16),
                       actor_every=2, target_every=3)
    bl = make_baseline(env, agent, make_buffer(10 * env.horizon, env.horizon, 2, 2), num_envs=E,
                       updates_per_iter=6, batch_size=32, random_iterations=2)
    hp = default_baseline_hparams(kind)
    state = jax.jit(bl.init)(jax.random.PRNGKey(0))
    state, _ = jax.jit(lambda s: bl.iteration(s, hp))(state)  # fills the buffer
    agent_state = state.agent.replace(step=jnp.int32(6))
    run = lambda sch: jax.jit(lambda a: bl.update_steps(a, state.buffer, jax.random.PRNGKey(5), hp,
                                                        6, 32, first_step=jnp.int32(6),
                                                        schedule=sch))(agent_state)
    (a_cond, m_cond), (a_unr, m_unr) = run("cond"), run("unrolled")
    chex.assert_trees_all_close(a_cond, a_unr, rtol=1e-5, atol=1e-5)
    chex.assert_trees_all_close(m_cond, m_unr, rtol=1e-5, atol=1e-5)
    assert float(m_unr["actor_updated"]) == pytest.approx(0.5)
    # the targets moved (step 6 and 9 are Polyak steps), so the comparison saw them
    assert not np.allclose(np.asarray(jax.tree.leaves(a_unr.target_critic_params)[0]),
                           np.asarray(jax.tree.leaves(agent_state.target_critic_params)[0]))
    with pytest.raises(ValueError, match="schedule"):
        bl.update_steps(agent_state, state.buffer, jax.random.PRNGKey(0), hp, 2, 8,
                        schedule="fast")


def test_graph_random_goals_change_the_graph_critics_batch_only():
    """hparams["graph_random_goals"]: at 0 the updates are those without the key, bit for bit;
    at 1 the graph critic trains on other goals (its parameters differ) while the agent's
    critic and actor, whose batch it does not touch, come out the same."""
    kind = "td3"
    env = ToyPointEnv()
    agent = make_agent(kind, 2, 2, env.action_low, env.action_high, hidden=(16, 16))
    bl = make_baseline(env, agent, make_buffer(10 * env.horizon, env.horizon, 2, 2), num_envs=E,
                       updates_per_iter=4, batch_size=32, random_iterations=2)
    hp = default_baseline_hparams(kind)
    state = jax.jit(bl.init)(jax.random.PRNGKey(0))
    state, _ = jax.jit(lambda s: bl.iteration(s, hp))(state)  # fills the buffer
    run = jax.jit(lambda h: bl.update_steps(state.agent, state.buffer, jax.random.PRNGKey(5), h,
                                            4, 32)[0])
    plain = run(hp)
    off = run({**hp, "graph_random_goals": jnp.float32(0.0)})
    on = run({**hp, "graph_random_goals": jnp.float32(1.0)})
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(off)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    chex.assert_trees_all_equal(plain.critic_params, on.critic_params)
    chex.assert_trees_all_equal(plain.actor_params, on.actor_params)
    assert not np.allclose(np.asarray(jax.tree.leaves(plain.graph_params)[0]),
                           np.asarray(jax.tree.leaves(on.graph_params)[0]))


def test_explore_after_reach_acts_at_random_after_the_first_reach_only():
    """Goals at the start (reached at once): with explore_after_reach 1 each exploring env acts
    as the policy up to and including the step of its first reach, then takes the uniform
    random actions a random-action rollout with the same keys takes; evaluation envs
    (explore False) and the share 0 act as without the option, bit for bit."""
    bl = toy_baseline()
    state = jax.jit(bl.init)(jax.random.PRNGKey(0))
    hp = default_baseline_hparams("td3")
    init = jax.vmap(bl.env.reset)(jax.random.split(jax.random.PRNGKey(2), 2 * E))
    init = init.replace(goal=init.obs)  # every env starts on its goal
    explore = jnp.asarray([True, False] * E)
    roll = jax.jit(lambda h, r: bl.rollout(state.agent, jax.random.PRNGKey(1), h,
                                           random_actions=r, explore=explore, init_state=init))
    plain = roll(hp, jnp.bool_(False))
    off = roll({**hp, "explore_after_reach": jnp.float32(0.0)}, jnp.bool_(False))
    on = roll({**hp, "explore_after_reach": jnp.float32(1.0)}, jnp.bool_(False))
    uniform = roll(hp, jnp.bool_(True))
    np.testing.assert_array_equal(np.asarray(off.actions), np.asarray(plain.actions))
    a_on, a_plain = np.asarray(on.actions), np.asarray(plain.actions)
    a_rand, hit = np.asarray(uniform.actions), np.asarray(on.reached)
    switched = 0
    for i in range(2 * E):
        first = int(np.argmax(hit[i])) if hit[i].any() else ToyPointEnv.horizon
        if not bool(explore[i]):
            np.testing.assert_array_equal(a_on[i], a_plain[i])
            continue
        np.testing.assert_array_equal(a_on[i, :first + 1], a_plain[i, :first + 1])
        np.testing.assert_array_equal(a_on[i, first + 1:], a_rand[i, first + 1:])
        switched += ToyPointEnv.horizon - 1 - first
    assert switched >= E  # the exploring envs did reach early, so the test saw random steps
    assert np.abs(a_on - a_plain).max() > 0.1
