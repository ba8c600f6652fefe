"""TD3 / SAC agents and the graph critic: hand-computed losses, schedules, an analytic probe."""

import functools
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cqm_jax.agents import check_agent_hparams, default_agent_hparams, make_agent
from cqm_jax.buffer import Batch

from jaxpr_eqns import eqns

OBS, ACT, B = 3, 2, 16
LOW, HIGH = np.array([-1.0, -0.25], np.float32), np.array([1.0, 0.25], np.float32)
HIDDEN = (16, 16)
GAMMA = 0.9


# ---- numpy reference of the networks ---------------------------------------------------------
def np_mlp(layers, x, head=None):
    """ReLU MLP from flax params {'Dense_i': {kernel, bias}}; `head` picks a twin-critic head."""
    names = sorted(layers, key=lambda n: int(n.split("_")[1]))
    for i, name in enumerate(names):
        w, b = np.asarray(layers[name]["kernel"]), np.asarray(layers[name]["bias"])
        if head is not None:
            w, b = w[head], b[head]
        x = x @ w + b
        if i < len(names) - 1:
            x = np.maximum(x, 0.0)
    return x


def np_actor_unit(params, o, g):
    return np.tanh(np_mlp(params["params"]["MLP_0"], np.concatenate([o, g], -1)))


def np_q(params, o, g, a_unit):
    x = np.concatenate([o, g, a_unit], -1)
    return np.stack([np_mlp(params["params"]["VmapMLP_0"], x, h)[:, 0] for h in (0, 1)])


def hand_batch(key, reward=None):
    ks = jax.random.split(key, 5)
    obs = jax.random.uniform(ks[0], (B, OBS), minval=-2, maxval=2)
    rew = jnp.where(jax.random.uniform(ks[4], (B,)) < 0.3, 0.0, -1.0) if reward is None else reward
    rew = rew.astype(jnp.float32)  # not weak-typed, like the buffer's rewards (no retrace)
    return Batch(obs=obs, action=jax.random.uniform(ks[1], (B, ACT), minval=LOW, maxval=HIGH),
                 next_obs=jax.random.uniform(ks[2], (B, OBS), minval=-2, maxval=2),
                 goal=jax.random.uniform(ks[3], (B, OBS), minval=-2, maxval=2), reward=rew)


@functools.cache
def compiled(kind):
    """One agent per kind (gamma 0.9, SAC alpha 0.5) and its jitted functions, shared by the
    tests so each compiles once; `update` asserts it is traced only once in this module."""
    agent = make_agent(kind, OBS, ACT, LOW, HIGH, hidden=HIDDEN, gamma=GAMMA, init_alpha=0.5)
    update = jax.jit(chex.assert_max_traces(agent.update, n=1))
    return agent, jax.jit(agent.init), update, jax.jit(agent.act, static_argnums=5)


def hparams(kind, **overrides):
    hp = default_agent_hparams(kind)
    hp.update({k: jnp.float32(v) for k, v in overrides.items()})
    return hp


# ---- construction --------------------------------------------------------------------------------
def test_bad_arguments_raise_value_error_naming_field():
    with pytest.raises(ValueError, match="kind"):
        make_agent("ddpg", OBS, ACT, LOW, HIGH)
    with pytest.raises(ValueError, match="obs_size"):
        make_agent("td3", 0, ACT, LOW, HIGH)
    with pytest.raises(ValueError, match="action_low"):
        make_agent("td3", OBS, 3, LOW, HIGH)
    with pytest.raises(ValueError, match="gamma"):
        make_agent("sac", OBS, ACT, LOW, HIGH, gamma=1.0)
    with pytest.raises(ValueError, match="actor_every"):
        make_agent("sac", OBS, ACT, LOW, HIGH, actor_every=0)
    with pytest.raises(ValueError, match="alpha_lr"):
        check_agent_hparams("sac", default_agent_hparams("td3"))
    with pytest.raises(ValueError, match="kind"):
        default_agent_hparams("ppo")


# ---- hand-computed losses ------------------------------------------------------------------------
def test_td3_losses_match_hand_computation():
    _, init, update, _ = compiled("td3")
    state = init(jax.random.PRNGKey(0))
    # Large rewards' clipping needs both ends: r = +5 forces y to 0, r = -50 forces y to -10.
    reward = jnp.concatenate([jnp.full(4, 5.0), jnp.full(4, -50.0), -jnp.ones(8)])
    batch = hand_batch(jax.random.PRNGKey(1), reward)
    graph_batch = hand_batch(jax.random.PRNGKey(2))
    # deterministic targets; the graph critic first with the paper's target (no termination)
    hp = hparams("td3", policy_noise=0.0, graph_reach_terminal=0.0)
    new, m = update(state, batch, graph_batch, jax.random.PRNGKey(3), hp)

    o, a, o2, g, r = (np.asarray(x) for x in (batch.obs, batch.action, batch.next_obs,
                                                batch.goal, batch.reward))
    a_unit = (a - (HIGH + LOW) / 2) / ((HIGH - LOW) / 2)
    q_next = np_q(state.target_critic_params, o2, g, np_actor_unit(state.target_actor_params, o2, g))
    y = np.clip(r + GAMMA * q_next.min(0), -1 / (1 - GAMMA), 0.0)
    assert np.all(y[:4] == 0.0) and np.all(y[4:8] == -10.0)
    q = np_q(state.critic_params, o, g, a_unit)
    np.testing.assert_allclose(m["critic_loss"], np.sum(np.mean((q - y) ** 2, axis=1)), rtol=1e-5)
    np.testing.assert_allclose(m["target_mean"], y.mean(), rtol=1e-5)

    # The actor loss is evaluated on the critic *after* this step's critic update (TD3 order).
    pi = np_actor_unit(state.actor_params, o, g)
    q1 = np_q(new.critic_params, o, g, pi)[0]
    np.testing.assert_allclose(m["actor_loss"], -q1.mean() + 0.01 * np.mean(pi ** 2), rtol=1e-5)

    go, ga, go2, gg, gr = (np.asarray(x) for x in (graph_batch.obs, graph_batch.action,
                                                     graph_batch.next_obs, graph_batch.goal,
                                                     graph_batch.reward))
    g_next = np_q(state.target_graph_params, go2, gg,
                  np_actor_unit(state.target_actor_params, go2, gg))
    gy = np.clip(gr + GAMMA * g_next.min(0), -10.0, 0.0)
    ga_unit = (ga - (HIGH + LOW) / 2) / ((HIGH - LOW) / 2)
    gq = np_q(state.graph_params, go, gg, ga_unit)
    np.testing.assert_allclose(m["graph_critic_loss"], np.sum(np.mean((gq - gy) ** 2, 1)),
                               rtol=1e-5)
    # graph_reach_terminal: a reaching transition (reward 0) ends there, its target is 0; the
    # agent critic's targets do not change
    assert 0 < np.sum(gr == 0) < len(gr)
    _, m1 = update(state, batch, graph_batch, jax.random.PRNGKey(3),
                   {**hp, "graph_reach_terminal": jnp.float32(1.0)})
    gy1 = np.where(gr == 0, 0.0, gy)
    assert np.any(gy1 != gy)
    np.testing.assert_allclose(m1["graph_critic_loss"], np.sum(np.mean((gq - gy1) ** 2, 1)),
                               rtol=1e-5)
    np.testing.assert_allclose(m1["graph_target_mean"], gy1.mean(), rtol=1e-5)
    np.testing.assert_allclose(m1["critic_loss"], m["critic_loss"], rtol=1e-6)
    np.testing.assert_allclose(m["reward_mean"], r.mean(), rtol=1e-6)
    np.testing.assert_allclose(m["graph_reward_mean"], gr.mean(), rtol=1e-6)


def test_sac_losses_match_hand_computation():
    agent, init, update, _ = compiled("sac")
    state = init(jax.random.PRNGKey(0))
    batch = hand_batch(jax.random.PRNGKey(1))
    key = jax.random.PRNGKey(3)
    new, m = update(state, batch, batch, key, hparams("sac"))
    k_critic, k_actor, _ = jax.random.split(key, 3)  # the update's documented key split

    o, a, o2, g, r = (np.asarray(x) for x in (batch.obs, batch.action, batch.next_obs,
                                                batch.goal, batch.reward))
    a2, logp2 = agent.actor.apply(state.actor_params, o2, g).sample_and_log_prob(seed=k_critic)
    a2, logp2 = np.asarray(a2), np.asarray(logp2)
    assert np.all(np.abs(a2) < 1.0)
    q_next = np_q(state.target_critic_params, o2, g, a2).min(0) - 0.5 * logp2  # alpha = 0.5
    y = np.clip(r + GAMMA * q_next, -10.0, 0.0)
    a_unit = (a - (HIGH + LOW) / 2) / ((HIGH - LOW) / 2)
    q = np_q(state.critic_params, o, g, a_unit)
    np.testing.assert_allclose(m["critic_loss"], np.sum(np.mean((q - y) ** 2, 1)), rtol=1e-4)
    # agent_reach_terminal: a reaching transition (reward 0) ends there, the agent critic's
    # target is 0 (not r + gamma (Q' - alpha log pi)); the graph critic's targets do not change
    assert 0 < np.sum(r == 0) < len(r)
    _, m1 = update(state, batch, batch, key, hparams("sac", agent_reach_terminal=1.0))
    y1 = np.where(r == 0, 0.0, y)
    assert np.all(y1[r == 0] > y[r == 0])
    np.testing.assert_allclose(m1["critic_loss"], np.sum(np.mean((q - y1) ** 2, 1)), rtol=1e-4)
    np.testing.assert_allclose(m1["target_mean"], y1.mean(), rtol=1e-4)
    np.testing.assert_allclose(m1["graph_critic_loss"], m["graph_critic_loss"], rtol=1e-6)

    a1, logp1 = agent.actor.apply(state.actor_params, o, g).sample_and_log_prob(seed=k_actor)
    logp1 = np.asarray(logp1)
    q_pi = np_q(new.critic_params, o, g, np.asarray(a1)).min(0)
    np.testing.assert_allclose(m["actor_loss"], np.mean(0.5 * logp1 - q_pi), rtol=1e-4)
    # L_alpha = -log_alpha * mean(log pi + target_entropy), target_entropy = -|A|.
    np.testing.assert_allclose(m["alpha_loss"], -math.log(0.5) * np.mean(logp1 - ACT), rtol=1e-4)
    # Adam's first step moves log_alpha by -lr * sign(grad), grad = entropy - target_entropy.
    entropy = -float(np.mean(logp1))
    step = float(new.log_alpha - state.log_alpha)
    np.testing.assert_allclose(step, -3e-4 * np.sign(entropy + ACT), rtol=1e-3)
    np.testing.assert_allclose(m["sac_alpha"], 0.5 * np.exp(step), rtol=1e-5)
    # alpha_lr 0 (config sac_alpha_lr 0): the temperature stays where it started
    fixed, m0 = update(state, batch, batch, key, {**hparams("sac"), "alpha_lr": jnp.float32(0)})
    assert float(fixed.log_alpha) == float(state.log_alpha)
    np.testing.assert_allclose(m0["sac_alpha"], 0.5, rtol=1e-6)
    # target_entropy t per dimension (config sac_target_entropy): L_alpha uses log pi + t |A|;
    # a target above the policy's entropy raises the temperature, below it lowers it
    for above in (1.0, -1.0):
        t = (entropy + above) / ACT
        moved, mt = update(state, batch, batch, key, hparams("sac", target_entropy=t))
        np.testing.assert_allclose(mt["alpha_loss"], -math.log(0.5) * np.mean(logp1 + t * ACT),
                                   rtol=1e-4)
        np.testing.assert_allclose(float(moved.log_alpha - state.log_alpha), 3e-4 * above,
                                   rtol=1e-3)


# ---- schedules -----------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_actor_every_2_polyak_every_10_and_a_single_trace(kind):
    _, init, update, _ = compiled(kind)
    state = init(jax.random.PRNGKey(0))
    flat = lambda p: np.concatenate([np.ravel(x) for x in jax.tree.leaves(p)])
    for step in range(12):  # new counters, keys and traced hparam values: no retrace
        hp = hparams(kind, actor_lr=1e-4 * (1 + step % 3), critic_lr=1e-3 * (1 + step % 2))
        new, m = update(state, hand_batch(jax.random.PRNGKey(100 + step)),
                        hand_batch(jax.random.PRNGKey(200 + step)), jax.random.PRNGKey(step), hp)
        assert float(m["actor_updated"]) == float(step % 2 == 0)
        assert np.array_equal(flat(new.actor_params), flat(state.actor_params)) == (step % 2 == 1)
        for target, online in (("target_critic_params", "critic_params"),
                               ("target_actor_params", "actor_params"),
                               ("target_graph_params", "graph_params")):
            assert not np.array_equal(flat(getattr(new, online)), flat(getattr(state, online))) \
                or online == "actor_params"
            expect = flat(getattr(state, target))
            if step % 10 == 0:
                expect = 0.995 * expect + 0.005 * flat(getattr(new, online))
            np.testing.assert_allclose(flat(getattr(new, target)), expect, rtol=1e-6, atol=1e-7)
        state = new
    assert int(state.step) == 12
    # compiled()'s update carries chex.assert_max_traces(n=1): it raised had anything retraced.


# ---- acting --------------------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_seeds_under_vmap_differ_and_act_differently(kind):
    agent, _, _, _ = compiled(kind)
    o, g = jnp.ones((5, OBS)), jnp.zeros((5, OBS))

    @jax.jit
    @jax.vmap
    def init_and_act(key):
        state = agent.init(key)
        return state, agent.act(state, o, g, jax.random.PRNGKey(1), hparams(kind), False)

    states, actions = init_and_act(jax.random.split(jax.random.PRNGKey(0), 4))
    kernels = states.critic_params["params"]["VmapMLP_0"]["Dense_0"]["kernel"]
    assert all(not np.allclose(kernels[0], kernels[i]) for i in range(1, 4))
    actions = np.asarray(actions)
    assert actions.shape == (4, 5, ACT)
    assert all(not np.allclose(actions[0], actions[i]) for i in range(1, 4))


def test_td3_exploration_bounds_noise_and_random_share():
    agent, init, _, _ = compiled("td3")
    state = init(jax.random.PRNGKey(0))
    n = 20_000
    o, g = jnp.zeros((n, OBS)), jnp.ones((n, OBS))
    act = jax.jit(lambda hp, explore_key: agent.act(state, o, g, explore_key, hp, True))
    greedy = np.asarray(agent.act(state, o[:1], g[:1], None, hparams("td3"), False))[0]
    assert np.all(np.abs(greedy) < 0.7 * HIGH)  # so that clipping barely touches the noise
    key = jax.random.PRNGKey(1)
    noisy = np.asarray(act(hparams("td3", random_eps=0.0), key))
    assert np.all(noisy >= LOW) and np.all(noisy <= HIGH)
    np.testing.assert_allclose(noisy.std(0), 0.1 * HIGH, rtol=0.05)  # 0.1 * a_max per dim
    assert np.all(np.abs(noisy.mean(0) - greedy) < 0.01 * HIGH)
    mixed = np.asarray(act(hparams("td3", expl_noise=0.0, random_eps=0.2), key))
    share = np.mean(np.any(np.abs(mixed - greedy) > 1e-6, axis=-1))
    assert abs(share - 0.2) < 5 * np.sqrt(0.2 * 0.8 / n)
    uniform = np.asarray(act(hparams("td3", random_eps=1.0), key))
    assert np.all(np.abs(uniform.mean(0)) < 0.03 * HIGH)
    np.testing.assert_allclose(uniform.std(0), HIGH / np.sqrt(3), rtol=0.03)


def test_sac_explore_samples_and_mean_is_deterministic():
    _, init, _, act = compiled("sac")
    state = init(jax.random.PRNGKey(0))
    o, g = jnp.zeros((2000, OBS)), jnp.ones((2000, OBS))
    hp = hparams("sac")
    mean_a = np.asarray(act(state, o, g, jax.random.PRNGKey(1), hp, False))
    np.testing.assert_allclose(mean_a, mean_a[:1].repeat(2000, 0), atol=1e-6)
    sampled = np.asarray(act(state, o, g, jax.random.PRNGKey(1), hp, True))
    assert np.all(sampled > LOW) and np.all(sampled < HIGH)
    assert np.all(sampled.std(0) > 0.1 * HIGH)


# ---- temporal distance ---------------------------------------------------------------------------
def test_temporal_distance_formula_min_over_twins_and_clamps():
    agent, init, _, _ = compiled("td3")
    state = init(jax.random.PRNGKey(0))
    q_min = -1 / (1 - GAMMA)

    def with_constant_q(q1, q2):
        # Zero the last layer and set its biases: Q_1 = q1, Q_2 = q2 for every input.
        params = jax.tree.map(lambda x: x, state.graph_params)
        last = params["params"]["VmapMLP_0"][f"Dense_{len(HIDDEN)}"]
        last["kernel"] = jnp.zeros_like(last["kernel"])
        last["bias"] = jnp.array([[q1], [q2]], jnp.float32)
        return state.replace(graph_params=params)

    o_i, o_j = jnp.zeros((4, OBS)), jnp.ones((4, OBS))
    td = jax.jit(agent.temporal_distance)
    for q1, q2 in ((0.1 * q_min, 0.5 * q_min), (0.5 * q_min, 0.1 * q_min)):
        d = td(with_constant_q(q1, q2), o_i, o_j)  # min over twins: the larger distance
        np.testing.assert_allclose(d, math.log(0.5) / math.log(GAMMA), rtol=1e-5)
    np.testing.assert_allclose(td(with_constant_q(3.0, 5.0), o_i, o_j), 0.0)  # Q > 0: d = 0
    far = td(with_constant_q(5 * q_min, 5 * q_min), o_i, o_j)  # below -1/(1-gamma): capped
    np.testing.assert_allclose(far, math.log(1e-6) / math.log(GAMMA), rtol=1e-4)
    # Broadcasting and the pairwise form agree with the networks, computed by hand.
    a, b = jax.random.normal(jax.random.PRNGKey(1), (5, OBS)), jnp.ones((3, OBS))
    pair = np.asarray(jax.jit(agent.pairwise_temporal_distance)(state, a, b))
    assert pair.shape == (5, 3) and np.all(np.isfinite(pair)) and np.all(pair >= 0)
    np.testing.assert_allclose(pair[:, 1], td(state, a, b[1]), rtol=1e-5)
    pi = np_actor_unit(state.actor_params, np.asarray(a), np.ones((5, OBS)))
    q = np_q(state.graph_params, np.asarray(a), np.ones((5, OBS)), pi).min(0)
    expected = np.maximum(np.log(np.clip(1 + (1 - GAMMA) * q, 1e-6, 1)) / np.log(GAMMA), 0)
    np.testing.assert_allclose(pair[:, 0], expected, rtol=1e-4, atol=1e-5)


# ---- probe: a goal-conditioned chain with analytic Q ---------------------------------------------
K = 4  # states 0..K; a > 0 steps forward (capped at K), a <= 0 stays


def chain_batch(key, n=256):
    """Uniform states, goals and actions; reward 0 when the next state is at or past the goal."""
    ks = jax.random.split(key, 3)
    k = jax.random.randint(ks[0], (n,), 0, K + 1).astype(jnp.float32)
    g = jax.random.randint(ks[1], (n,), 0, K + 1).astype(jnp.float32)
    a = jax.random.uniform(ks[2], (n, 1), minval=-1.0, maxval=1.0)
    nxt = jnp.where(a[:, 0] > 0, jnp.minimum(k + 1, K), k)
    return Batch(obs=k[:, None], action=a, next_obs=nxt[:, None], goal=g[:, None],
                 reward=jnp.where(nxt >= g, 0.0, -1.0))


def chain_q_star(k, g, forward):
    """Optimal Q: n = g - k steps to the goal; rewards -1 until the step that reaches it.

    Q*(forward) = -(1 - gamma^(n-1)) / (1 - gamma), Q*(stay) = -1 + gamma Q*(forward); 0 once
    k >= g. So TemporalDist (paper Eq. 3) reads n - 1 for the optimal policy.
    """
    if g <= k:
        return 0.0
    q_fwd = -(1 - GAMMA ** (g - k - 1)) / (1 - GAMMA)
    return q_fwd if forward else -1 + GAMMA * q_fwd


@pytest.mark.parametrize("kind,dtype", [("td3", "float32"), ("sac", "float32"),
                                        ("td3", "bfloat16"), ("sac", "bfloat16")])
def test_probe_chain_learns_analytic_q_and_temporal_distance(kind, dtype):
    # Fast targets (tau 0.05 every step) so 2,000 steps propagate values 4 states back; SAC's
    # temperature is held at 1e-3 so its soft Q is the plain Q* to within ~0.05. With bfloat16
    # hidden layers (activation_dtype) the same tolerances hold.
    agent = make_agent(kind, 1, 1, [-1.0], [1.0], hidden=(32, 32), gamma=GAMMA, target_every=1,
                       init_alpha=1e-3, activation_dtype=dtype)
    hp = hparams(kind, tau=0.05, **({"alpha_lr": 0.0} if kind == "sac" else {}))

    @jax.jit
    def train(key):
        def _step(state, k):
            k1, k2, k3 = jax.random.split(k, 3)
            return agent.update(state, chain_batch(k1), chain_batch(k2), k3, hp)[0], None
        k_init, k_train = jax.random.split(key)
        # the chain's states feed the normaliser once (norm_from_rollouts, the default)
        init = agent.observe(agent.init(k_init), jnp.arange(K + 1.0)[:, None], hp)
        return jax.lax.scan(_step, init, jax.random.split(k_train, 2000))[0]

    state = train(jax.random.PRNGKey(0))
    ks, gs = (x.ravel().astype(np.float32) for x in np.meshgrid(np.arange(K + 1),
                                                                 np.arange(K + 1), indexing="ij"))
    o, g = jnp.asarray(ks)[:, None], jnp.asarray(gs)[:, None]
    on, gn = agent.normalise_obs(state.norm, o), agent.normalise_obs(state.norm, g)
    for forward, a in ((True, 0.8), (False, -0.8)):
        q = np.asarray(agent.critic.apply(state.critic_params, on, gn, jnp.full((len(ks), 1), a)))
        q_star = np.array([chain_q_star(k, gg, forward) for k, gg in zip(ks, gs)])
        assert np.abs(q - q_star[None]).max() < 0.35, (forward, q - q_star)
    ahead = gs > ks
    pi = np.asarray(agent.act(state, o, g, None, hp, False))[:, 0]
    assert np.all(pi[ahead] > 0.1), pi
    d = np.asarray(agent.temporal_distance(state, o, g))
    np.testing.assert_allclose(d[ahead], (gs - ks - 1)[ahead], atol=0.5)
    # parameters and optimiser state stay float32 whatever the activations
    assert {x.dtype for x in jax.tree.leaves(state)} <= {jnp.dtype(jnp.float32),
                                                         jnp.dtype(jnp.int32)}, dtype


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_td3_actor_step_reads_q1_without_the_second_head(dtype):
    """``_q1`` equals the twin critic's first head, and the TD3 actor loss's gradient program
    never runs the twin ensemble (no matmul batched over the 2 heads)."""
    agent = make_agent("td3", OBS, ACT, LOW, HIGH, hidden=HIDDEN, activation_dtype=dtype)
    state = agent.init(jax.random.PRNGKey(3))
    b = hand_batch(jax.random.PRNGKey(4))
    a = jax.random.uniform(jax.random.PRNGKey(5), (B, ACT), minval=-1, maxval=1)
    tol = 1e-6 if dtype == "float32" else 1e-2  # a single matmul against the batched pair:
    np.testing.assert_allclose(agent._q1(state.critic_params, b.obs, b.goal, a),  # another
                               agent._q(state.critic_params, b.obs, b.goal, a)[0],  # order
                               rtol=tol, atol=tol)
    hp = hparams("td3")
    grad = jax.make_jaxpr(jax.grad(lambda p: agent.actor_loss(
        p, state.critic_params, state.log_alpha, b.obs, b.goal, None, hp)[0]))(
        state.actor_params)
    dots = [e for e in eqns(grad.jaxpr) if e.primitive.name == "dot_general"]
    # the twin ensemble would show as matmuls batched over the heads
    batch = [e.params["dimension_numbers"][1] for e in dots]
    assert dots and all(b == ((), ()) for b in batch), batch


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_activation_dtype_sets_the_hidden_matmuls_only(kind):
    """activation_dtype bfloat16: the hidden-layer matmuls after the first take bfloat16
    operands; the first and the output layer float32 ones, the first's result cast to
    bfloat16 at once; outputs are float32; parameters
    have the same names and initial values as with float32; and no gradient sum over the
    batch (the bias gradients) runs in bfloat16."""
    hidden = (16, 16, 16)
    o, a = jnp.ones((4, OBS)), jnp.ones((4, ACT))
    init = {}
    for dtype, hidden_dt in (("float32", jnp.float32), ("bfloat16", jnp.bfloat16)):
        agent = make_agent(kind, OBS, ACT, LOW, HIGH, hidden=hidden, activation_dtype=dtype)
        state = agent.init(jax.random.PRNGKey(0))
        init[dtype] = (state.critic_params, state.actor_params)
        for fn, params in ((lambda p: agent.critic.apply(p, o, o, a), state.critic_params),
                           (lambda p: agent.actor.apply(p, o, o), state.actor_params)):
            out = jax.eval_shape(fn, params)
            jaxpr = jax.make_jaxpr(fn)(params)
            dots = [e for e in eqns(jaxpr.jaxpr) if e.primitive.name == "dot_general"]
            in_dt = [tuple(v.aval.dtype for v in e.invars) for e in dots]
            f32, low = (jnp.dtype(jnp.float32),) * 2, (jnp.dtype(hidden_dt),) * 2
            assert in_dt == [f32] + [low] * (len(hidden) - 1) + [f32], (dtype, in_dt)
            # every hidden activation (the ReLUs, the first layer's included) is in the
            # activation dtype
            relus = [e for e in eqns(jaxpr.jaxpr) if e.primitive.name == "max"]
            assert len(relus) == len(hidden), relus
            assert all(e.outvars[0].aval.dtype == hidden_dt for e in relus), (dtype, relus)
            leaves = jax.tree.leaves(out, is_leaf=lambda x: hasattr(x, "dtype"))
            assert all(getattr(x, "dtype", jnp.float32) == jnp.float32 for x in leaves), out
        loss = lambda p: jnp.sum(agent.critic.apply(p, o, o, a))
        grad_jaxpr = jax.make_jaxpr(jax.grad(loss))(state.critic_params)
        sums = [e for e in eqns(grad_jaxpr.jaxpr) if e.primitive.name == "reduce_sum"]
        assert sums and all(e.outvars[0].aval.dtype == jnp.float32 for e in sums), (
            dtype, [e.outvars[0].aval for e in sums])
    chex.assert_trees_all_equal(init["float32"], init["bfloat16"])
    with pytest.raises(ValueError, match="activation_dtype.*'float16'"):
        make_agent(kind, OBS, ACT, LOW, HIGH, activation_dtype="float16")


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_fused_critics_make_the_separate_critics_updates(kind):
    """fuse_critics (one vmap over the stacked agent and graph critics) gives the updates of the
    two separate TD steps, over several steps with actor and Polyak steps among them, with fewer
    matmuls in the program."""
    hp = {k: jnp.float32(v) for k, v in default_agent_hparams(kind).items()}
    hp["tau"] = jnp.float32(0.05)
    # each kind turns one of the two reach-terminal switches on: both critics' targets of the
    # separate path (critic_target, graph_target) are compared with the fused one on and off
    hp["agent_reach_terminal"] = jnp.float32(kind == "sac")
    hp["graph_reach_terminal"] = jnp.float32(kind == "td3")

    def batch(key):
        ks = jax.random.split(key, 5)
        return Batch(obs=jax.random.normal(ks[0], (32, 6)),
                     action=jax.random.uniform(ks[1], (32, 2), minval=-1, maxval=1),
                     next_obs=jax.random.normal(ks[2], (32, 6)), goal=jax.random.normal(ks[3], (32, 6)),
                     reward=-(jax.random.uniform(ks[4], (32,)) > 0.5).astype(jnp.float32))

    key = jax.random.PRNGKey(1)
    out, dots = {}, {}
    for fuse in (False, True):
        agent = make_agent(kind, 6, 2, [-1, -1], [1, 1], hidden=(16, 16), target_every=3,
                           fuse_critics=fuse)
        state = agent.init(jax.random.PRNGKey(0))
        step = jax.jit(lambda s, i: agent.update(s, batch(jax.random.fold_in(key, i)),
                                                 batch(jax.random.fold_in(key, 100 + i)),
                                                 jax.random.fold_in(key, 200 + i), hp))
        for i in range(7):
            state, met = step(state, i)
        out[fuse] = (state, met)
        dots[fuse] = str(jax.make_jaxpr(lambda s: agent.update(s, batch(key), batch(key), key,
                                                               hp))(state)).count("dot_general")
    chex.assert_trees_all_close(out[False], out[True], rtol=2e-5, atol=2e-5)
    assert dots[True] < dots[False]


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_norm_from_rollouts_picks_what_feeds_the_normaliser(kind):
    """``norm_from_rollouts`` on: ``observe`` merges collected observations (any leading dims)
    into the running mean/variance and ``update`` leaves it alone; off: ``observe`` is a no-op
    and ``update`` merges its batch's obs."""
    agent = make_agent(kind, OBS, ACT, LOW, HIGH, hidden=HIDDEN)
    state = agent.init(jax.random.PRNGKey(0))
    on, off = hparams(kind), hparams(kind, norm_from_rollouts=0.0)
    assert float(on["norm_from_rollouts"]) == 1.0
    rows = jax.random.normal(jax.random.PRNGKey(1), (4, 5, OBS)) * 3.0 + 2.0
    seen = agent.observe(state, rows, on)
    flat = np.asarray(rows).reshape(-1, OBS)
    np.testing.assert_allclose(seen.norm.count, 20.0)
    np.testing.assert_allclose(seen.norm.mean, flat.mean(0), rtol=1e-5)
    np.testing.assert_allclose(seen.norm.var, flat.var(0), rtol=1e-4)
    np.testing.assert_array_equal(agent.observe(state, rows, off).norm.var, state.norm.var)
    b = hand_batch(jax.random.PRNGKey(2))
    upd = lambda s, hp: agent.update(s, b, b, jax.random.PRNGKey(3), hp)[0].norm
    kept = upd(seen, on)
    for x, y in ((kept.count, seen.norm.count), (kept.mean, seen.norm.mean),
                 (kept.var, seen.norm.var)):
        np.testing.assert_array_equal(x, y)
    merged = upd(state, off)
    np.testing.assert_allclose(merged.count, B)
    np.testing.assert_allclose(merged.mean, np.asarray(b.obs).mean(0), rtol=1e-5)
