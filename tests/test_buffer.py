"""Episode buffer and HER "future" relabelling (SPEC section 2, "HER")."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cqm_jax.buffer import make_buffer

H, OBS, ACT = 20, 4, 2
GOAL_RADIUS = 0.5
STORED_GOAL_MARK = -7.0  # obs[..., 2] of every stored (non-relabelled) goal


def reward_fn(achieved, goal):
    """The env's test on the first two coordinates (x-y), 0 reached / -1 otherwise."""
    d = jnp.linalg.norm(achieved[..., :2] - goal[..., :2], axis=-1)
    return (d <= GOAL_RADIUS).astype(jnp.float32) - 1.0


def episodes(first_id, n, key):
    """n episodes whose obs encode (episode id, t) in coordinates 3 and 2, x-y a random walk."""
    xy = jnp.cumsum(0.4 * jax.random.normal(key, (n, H + 1, 2)), axis=1)
    t = jnp.broadcast_to(jnp.arange(H + 1, dtype=jnp.float32)[None, :, None], (n, H + 1, 1))
    ep = jnp.broadcast_to((first_id + jnp.arange(n, dtype=jnp.float32))[:, None, None],
                          (n, H + 1, 1))
    obs = jnp.concatenate([xy, t, ep], axis=-1)
    actions = jax.random.uniform(key, (n, H, ACT), minval=-1, maxval=1)
    goals = jnp.concatenate([xy[:, :H] + 1.0, jnp.full((n, H, 1), STORED_GOAL_MARK),
                             ep[:, :H]], axis=-1)
    return obs, actions, goals


@pytest.fixture(scope="module")
def filled():
    buf = make_buffer(capacity=8 * H + 5, horizon=H, obs_size=OBS, action_size=ACT)
    state = buf.init()
    obs, actions, goals = episodes(0, 6, jax.random.PRNGKey(0))
    state = buf.add(state, obs, actions, goals)
    return buf, state, (obs, actions, goals)


def test_make_buffer_sizes_and_errors():
    buf = make_buffer(capacity=2_500_000, horizon=150, obs_size=6, action_size=2)
    assert buf.n_episodes == 16_666 and buf.capacity == 16_666 * 150
    with pytest.raises(ValueError, match="capacity"):
        make_buffer(capacity=10, horizon=20, obs_size=1, action_size=1)
    with pytest.raises(ValueError, match="horizon"):
        make_buffer(capacity=10, horizon=0, obs_size=1, action_size=1)
    small = make_buffer(capacity=4 * H, horizon=H, obs_size=OBS, action_size=ACT)
    with pytest.raises(ValueError, match="batch_size"):
        small.sample_her(small.init(), jax.random.PRNGKey(0), 0, 0.5, reward_fn)
    with pytest.raises(ValueError, match="n_episodes=4"):
        small.add(small.init(), *episodes(0, 5, jax.random.PRNGKey(0)))


def test_ring_overwrite_keeps_newest():
    buf = make_buffer(capacity=3 * H, horizon=H, obs_size=OBS, action_size=ACT)
    state = buf.init()
    for first in (0, 2):  # episodes 0, 1 then 2, 3: 3 overwrites slot 0
        state = buf.add(state, *episodes(first, 2, jax.random.PRNGKey(first)))
    assert int(state.size) == 3 and int(state.insert_pos) == 1
    np.testing.assert_array_equal(np.asarray(state.obs[:, 0, 3]), [3.0, 1.0, 2.0])
    np.testing.assert_array_equal(np.asarray(state.goals[:, 5, 3]), [3.0, 1.0, 2.0])


def test_samples_only_filled_episodes_and_transitions_match(filled):
    buf, state, (obs, actions, goals) = filled
    batch, ep, t, _, relabel = buf.sample_her_with_indices(
        state, jax.random.PRNGKey(1), 4096, 0.0, reward_fn)
    ep, t = np.asarray(ep), np.asarray(t)
    assert ep.min() == 0 and ep.max() == 5 and t.min() == 0 and t.max() == H - 1
    assert not np.any(np.asarray(relabel))
    np.testing.assert_array_equal(batch.obs, np.asarray(obs)[ep, t])
    np.testing.assert_array_equal(batch.next_obs, np.asarray(obs)[ep, t + 1])
    np.testing.assert_array_equal(batch.action, np.asarray(actions)[ep, t])
    np.testing.assert_array_equal(batch.goal, np.asarray(goals)[ep, t])


@pytest.mark.parametrize("future_cap", [150, 5])
def test_relabelled_goals_same_episode_strictly_future_within_cap(filled, future_cap):
    buf, state, (obs, _, _) = filled
    batch, ep, t, future_t, _ = buf.sample_her_with_indices(
        state, jax.random.PRNGKey(2), 8192, 1.0, reward_fn, future_cap=future_cap)
    goal, o = np.asarray(batch.goal), np.asarray(batch.obs)
    # Same episode (id coordinate) and a later time index, read back from the stored episode.
    np.testing.assert_array_equal(goal[:, 3], o[:, 3])
    goal_t, obs_t = goal[:, 2], o[:, 2]
    assert np.all(goal_t >= obs_t + 1)
    assert np.all(goal_t <= np.minimum(obs_t + future_cap, H))
    np.testing.assert_array_equal(goal_t, np.asarray(future_t))
    np.testing.assert_array_equal(goal, np.asarray(obs)[np.asarray(ep), np.asarray(future_t)])
    # The offset is uniform on 1..min(H - t, cap): check the transitions at t = 0.
    at0 = np.asarray(t) == 0
    offsets = goal_t[at0].astype(int)
    span = min(H, future_cap)
    counts = np.bincount(offsets, minlength=span + 1)[1:]
    assert counts.size == span and np.all(counts > 0)
    expected = at0.sum() / span
    chi2 = np.sum((counts - expected) ** 2 / expected)
    assert chi2 < span + 6 * np.sqrt(2 * span)  # ~6 sigma of a chi-square with span dof


def test_rewards_match_env_test(filled):
    buf, state, _ = filled
    batch = buf.sample_her(state, jax.random.PRNGKey(3), 4096, 0.5, reward_fn)
    d = np.linalg.norm(np.asarray(batch.next_obs)[:, :2] - np.asarray(batch.goal)[:, :2], axis=-1)
    np.testing.assert_array_equal(np.asarray(batch.reward), np.where(d <= GOAL_RADIUS, 0.0, -1.0))
    # Goal = next_obs happens (offset 1) and must give reward 0, so both values occur.
    assert set(np.unique(batch.reward)) == {0.0, -1.0}


def test_her_ratio_holds_statistically_and_may_be_traced(filled):
    buf, state, _ = filled
    n = 20_000
    sample = jax.jit(lambda k, r: buf.sample_her(state, k, n, r, reward_fn))
    for ratio in (0.0, 0.3, 0.8, 1.0):
        batch = sample(jax.random.PRNGKey(4), jnp.float32(ratio))
        relabelled = np.mean(np.asarray(batch.goal[:, 2]) != STORED_GOAL_MARK)
        assert abs(relabelled - ratio) < 5 * np.sqrt(ratio * (1 - ratio) / n) + 1e-9, ratio


def test_vmap_over_seeds_and_uint8_obs():
    buf = make_buffer(capacity=4 * H, horizon=H, obs_size=OBS, action_size=ACT,
                      obs_dtype=jnp.uint8)
    n_seeds = 3
    states = jax.vmap(lambda _: buf.init())(jnp.arange(n_seeds))
    obs, actions, goals = episodes(0, 2, jax.random.PRNGKey(5))
    obs_u8 = (jnp.abs(obs) * 10).astype(jnp.uint8)
    goals_u8 = (jnp.abs(goals) * 10).astype(jnp.uint8)
    seed_obs = jnp.stack([obs_u8 + i for i in range(n_seeds)])
    states = jax.vmap(buf.add, in_axes=(0, 0, None, None))(states, seed_obs, actions, goals_u8)
    assert states.obs.dtype == jnp.uint8 and states.obs.shape == (n_seeds, 4, H + 1, OBS)
    u8_reward = lambda a, g: reward_fn(a.astype(jnp.float32), g.astype(jnp.float32))
    ratios = jnp.array([0.0, 0.5, 1.0])
    batches = jax.vmap(lambda s, k, r: buf.sample_her(s, k, 64, r, u8_reward))(
        states, jax.random.split(jax.random.PRNGKey(6), n_seeds), ratios)
    assert batches.obs.dtype == jnp.uint8 and batches.obs.shape == (n_seeds, 64, OBS)
    # Each seed samples its own buffer: the obs offset i identifies the seed's data.
    ep = np.asarray(batches.obs[:, :, 3]).astype(int)
    for i in range(n_seeds):
        assert set(np.unique(ep[i]) - i) <= {0, 10}
    assert np.all(np.asarray(batches.goal[0, :, 2]) == int(abs(STORED_GOAL_MARK) * 10))


def test_redraw_reached_keeps_unreached_goals_and_drops_still_episodes():
    """her_redraw_reached: a relabelled goal the start already reaches is redrawn; an episode
    that never leaves the radius keeps its own goal; the draws of the paper's rule stay."""
    buf = make_buffer(capacity=4 * H, horizon=H, obs_size=OBS, action_size=ACT)
    obs, actions, goals = episodes(0, 2, jax.random.PRNGKey(7))
    steps = jnp.arange(H + 1, dtype=jnp.float32)
    still = jnp.zeros((H + 1, 2))  # episode 0 stands at the origin
    moving = jnp.stack([0.4 * steps, jnp.zeros(H + 1)], axis=-1)  # episode 1: 0.4 a step along x
    obs = obs.at[:, :, :2].set(jnp.stack([still, moving]))
    state = buf.add(buf.init(), obs, actions, goals)
    n, key = 20_000, jax.random.PRNGKey(8)
    plain = buf.sample_her_with_indices(state, key, n, 1.0, reward_fn)
    batch, ep, t, future_t, relabel = jax.jit(
        lambda k: buf.sample_her_with_indices(state, k, n, 1.0, reward_fn, redraw_reached=3))(key)
    ep, t, future_t, relabel = map(np.asarray, (ep, t, future_t, relabel))
    # episode, time and the first future draw are the paper rule's own
    np.testing.assert_array_equal(ep, plain[1])
    np.testing.assert_array_equal(t, plain[2])
    goal = np.asarray(batch.goal)
    start_reached = np.asarray(reward_fn(batch.obs, batch.goal)) == 0.0
    # no relabelled goal is reached at the start; the still episode is never relabelled
    assert not np.any(start_reached & relabel)
    assert not np.any(relabel[ep == 0]) and np.all(goal[ep == 0, 2] == STORED_GOAL_MARK)
    np.testing.assert_array_equal(goal[relabel], np.asarray(obs)[ep[relabel], future_t[relabel]])
    assert np.all(future_t[relabel] >= t[relabel] + 2)  # offset 1 (0.4 away) is reached
    # moving episode: t = H - 1 (whose one future step is reached) keeps its goal; elsewhere a
    # sample keeps it only when all 4 draws are offset 1, chance (1 / (H - t))^4
    mov = ep == 1
    assert not np.any(relabel[mov & (t == H - 1)])
    rest = mov & (t < H - 1)
    expected = np.sum((1.0 / (H - t[rest])) ** 4)
    assert abs(np.sum(~relabel[rest]) - expected) < 5 * np.sqrt(expected) + 1
    first_offset1 = mov & (np.asarray(plain[3]) == t + 1) & relabel
    assert first_offset1.sum() > 100 and np.all(future_t[first_offset1] > t[first_offset1] + 1)
    kept = mov & (np.asarray(plain[3]) > t + 1)
    np.testing.assert_array_equal(future_t[kept], np.asarray(plain[3])[kept])
    for bad in (-1, True, 1.5):
        with pytest.raises(ValueError, match="redraw_reached"):
            buf.sample_her(state, key, 8, 1.0, reward_fn, redraw_reached=bad)


def test_random_goals_come_from_any_filled_episode_and_time_with_their_reward(filled):
    """``with_random_goals``: share 0 leaves the batch as it is; share 1 makes every goal an
    observation o[e, t] of a filled episode (ids 0-5, any t in [0, H], o_H included), from
    other episodes than the sample's own (what HER "future" never pairs), with the reward of
    the env's test on the new goal; a traced share holds statistically."""
    buf, state, (obs, _, _) = filled
    batch = buf.sample_her(state, jax.random.PRNGKey(11), 4096, 1.0, reward_fn)
    same = buf.with_random_goals(state, jax.random.PRNGKey(12), batch, 0.0, reward_fn)
    for a, b in zip(jax.tree.leaves(batch), jax.tree.leaves(same)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rnd = buf.with_random_goals(state, jax.random.PRNGKey(12), batch, 1.0, reward_fn)
    g = np.asarray(rnd.goal)
    ep, t = g[:, 3].astype(int), g[:, 2].astype(int)
    assert set(np.unique(ep)) == set(range(6)) and t.min() == 0 and t.max() == H
    np.testing.assert_array_equal(g, np.asarray(obs)[ep, t])  # real observations
    assert np.mean(ep != np.asarray(batch.obs)[:, 3].astype(int)) > 0.7
    d = np.linalg.norm(np.asarray(rnd.next_obs)[:, :2] - g[:, :2], axis=-1)
    np.testing.assert_array_equal(np.asarray(rnd.reward), np.where(d <= GOAL_RADIUS, 0.0, -1.0))
    np.testing.assert_array_equal(np.asarray(rnd.obs), np.asarray(batch.obs))
    f = jax.jit(lambda s: buf.with_random_goals(state, jax.random.PRNGKey(13), batch, s,
                                                reward_fn))
    changed = np.mean(np.any(np.asarray(f(jnp.float32(0.3)).goal) != np.asarray(batch.goal), -1))
    # a redrawn goal equals the old one only when it is the same observation (rare)
    assert abs(changed - 0.3) < 5 * np.sqrt(0.3 * 0.7 / 4096) + 0.01
