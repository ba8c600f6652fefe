"""Curriculum: counts and uncertainty, Eq. 5 picks (closed-form two-item probability, top-k,
fallbacks), KDE KL against closed-form Gaussian KLs, alpha's limits."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cqm_jax import curriculum as cur


def test_counts_uncertainty_and_reset():
    st = cur.init_curriculum(4)
    np.testing.assert_allclose(cur.uncertainty(st, 0.5), np.full(4, 2.0))  # no counts: mu = 0
    st = cur.update_counts(st, jnp.array([[0, 0, 1], [3, 0, 2]]),
                           mask=jnp.array([[1, 1, 1], [1, 0, 0]], bool))
    np.testing.assert_array_equal(st.counts, [2, 1, 0, 1])
    mu = np.array([2, 1, 0, 1]) / 4
    np.testing.assert_allclose(cur.uncertainty(st, 1e-2), 1 / (mu + 1e-2), rtol=1e-6)
    eta_nodes = cur.node_uncertainty(st, jnp.array([3, -1, 0]), 1e-2)
    np.testing.assert_allclose(eta_nodes, [1 / (0.25 + 1e-2), 0.0, 1 / (0.5 + 1e-2)], rtol=1e-6)
    assert float(jnp.sum(cur.reset_counts(st).counts)) == 0.0


def p_first_wins(a, b):
    """P(a * u1 > b * u2) for independent u ~ U(0, 1)."""
    return 1 - b / (2 * a) if a >= b else a / (2 * b)


N_DRAWS = 20000
_pick = jax.jit(jax.vmap(cur.sample_curriculum_goal, in_axes=(0, None, None, None, None, None)),
                static_argnums=5)
_pick_reachable = jax.jit(jax.vmap(
    lambda k, lm, mask, geo, eta, top_k: cur.sample_curriculum_goal(
        k, lm, mask, geo, eta, top_k, reachable_only=True),
    in_axes=(0, None, None, None, None, None)), static_argnums=5)


@pytest.mark.parametrize("eta", [(3.0, 1.0), (1.0, 1.0), (0.5, 4.0)])
def test_two_item_pick_probability_matches_closed_form(eta):
    keys = jax.random.split(jax.random.PRNGKey(0), N_DRAWS)
    landmarks = jnp.array([[1.0, 0.0], [2.0, 0.0]])
    _, idx = _pick(keys, landmarks, jnp.ones(2, bool), jnp.array([4.0, 7.0]), jnp.array(eta), 2)
    freq = float(jnp.mean(idx == 0))
    p = p_first_wins(*eta)
    assert abs(freq - p) < 4.5 * np.sqrt(p * (1 - p) / N_DRAWS) + 1e-9


def test_top_k_by_geodesic_excludes_unreachable_and_masked():
    keys = jax.random.split(jax.random.PRNGKey(1), 4000)
    landmarks = jnp.arange(6.0)[:, None] * jnp.ones((1, 3))
    mask = jnp.array([1, 1, 1, 1, 0, 1], bool)
    geo = jnp.array([1.0, 5.0, jnp.inf, 3.0, 9.0, 2.0])  # node 4 masked, node 2 unreachable
    eta = jnp.array([1.0, 1.0, 100.0, 2.0, 100.0, 100.0])  # top-2 = {1, 3}
    goals, idx = _pick_reachable(keys, landmarks, mask, geo, eta, 2)
    idx = np.asarray(idx)
    assert set(np.unique(idx)) == {1, 3}
    np.testing.assert_allclose(np.asarray(goals)[:, 0], idx)
    assert abs(np.mean(idx == 3) - p_first_wins(2.0, 1.0)) < 0.03
    # nothing reachable: all valid nodes compete by eta; no valid node: idx -1
    _, idx = _pick_reachable(keys[:2000], landmarks, mask, jnp.full(6, jnp.inf), eta, 2)
    idx = np.asarray(idx)
    assert set(np.unique(idx)) <= {0, 1, 2, 3, 5} and np.mean(idx == 2) > 0.2
    _, idx = _pick_reachable(keys[:8], landmarks, jnp.zeros(6, bool), geo, eta, 2)
    assert np.all(np.asarray(idx) == -1)
    with pytest.raises(ValueError, match="top_k"):
        cur.sample_curriculum_goal(keys[0], landmarks, mask, geo, eta, 7)


def test_top_k_as_eq5_reads_ranks_unreachable_first():
    """reachable_only=0: an unreachable (inf) node counts as the farthest, masked ones never."""
    keys = jax.random.split(jax.random.PRNGKey(2), 4000)
    landmarks = jnp.arange(6.0)[:, None] * jnp.ones((1, 3))
    mask = jnp.array([1, 1, 1, 1, 0, 1], bool)
    geo = jnp.array([1.0, 5.0, jnp.inf, 3.0, 9.0, jnp.nan])  # 4 masked; 2 and 5 unreachable
    eta = jnp.array([1.0, 100.0, 2.0, 100.0, 100.0, 1.0])  # top-2 = {2, 5}
    pick = jax.jit(jax.vmap(lambda k: cur.sample_curriculum_goal(
        k, landmarks, mask, geo, eta, 2, reachable_only=0.0)))
    _, idx = pick(keys)
    idx = np.asarray(idx)
    assert set(np.unique(idx)) == {2, 5}
    assert abs(np.mean(idx == 2) - p_first_wins(2.0, 1.0)) < 0.03


def kl_gauss(d, m, s):
    """Closed form KL(N(0, I) || N(m, s^2 I))."""
    return d / 2 * (1 / s ** 2 - 1 - np.log(1 / s ** 2)) + np.sum(np.square(m)) / (2 * s ** 2)


def kl_smoothed(d, m, s, h):
    """Large-sample limit of kde_kl for the same pair: in q-normalised coordinates
    p = N(-m/s, I/s^2), q = N(0, I); the KDEs add h^2 to each variance; expectation over p."""
    mp, vp = -np.asarray(m) / s, np.full(d, 1 / s ** 2)

    def xent(mu, v):
        return np.sum(-0.5 * np.log(2 * np.pi * v) - (vp + (mp - mu) ** 2) / (2 * v))
    return xent(mp, vp + h ** 2) - xent(np.zeros(d), 1 + h ** 2)


kde_kl = jax.jit(cur.kde_kl, static_argnames="chunk_size")
D, M_SHIFT, S = 2, np.array([1.0, 0.0]), 1.5


def gaussian_samples(seed, n):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, D))
    q = M_SHIFT + S * rng.normal(size=(n, D))
    return jnp.asarray(p, jnp.float32), jnp.asarray(q, jnp.float32)


def test_kde_kl_matches_closed_form():
    p, q = gaussian_samples(0, 4000)
    # paper bandwidth 0.1: the estimate carries a finite-sample bias (p's own kernel), +0.07 at
    # 4000 samples; tolerance 0.12 (25%) around the closed form 0.478
    kl = float(kde_kl(p, q, 0.1))
    assert abs(kl - kl_gauss(D, M_SHIFT, S)) < 0.12
    # a wide bandwidth: equals the smoothed closed form (0.351) to 0.02, not the raw one (0.478)
    kl = float(kde_kl(p, q, 1.0))
    assert abs(kl - kl_smoothed(D, M_SHIFT, S, 1.0)) < 0.02
    assert abs(kl - kl_gauss(D, M_SHIFT, S)) > 0.1
    # same distribution: near zero; affine change of units on both: the same value
    p2, _ = gaussian_samples(1, 4000)
    assert abs(float(kde_kl(p, p2, 1.0))) < 0.02
    np.testing.assert_allclose(float(kde_kl(10 * p - 3, 10 * q - 3, 1.0)), kl, rtol=1e-3)


def test_kde_kl_masks_and_chunking():
    p, q = gaussian_samples(2, 300)
    ref = float(kde_kl(p[:200], q[:250], 0.1, chunk_size=64))
    junk_p = jnp.concatenate([p[:200], 1e3 * jnp.ones((100, D))])
    junk_q = jnp.concatenate([q[:250], -1e3 * jnp.ones((50, D))])
    mask_p, mask_q = jnp.arange(300) < 200, jnp.arange(300) < 250
    got = float(kde_kl(junk_p, junk_q, 0.1, mask_p, mask_q, chunk_size=64))
    np.testing.assert_allclose(got, ref, rtol=1e-4)
    np.testing.assert_allclose(float(kde_kl(junk_p, junk_q, 0.1, mask_p, mask_q, chunk_size=300)),
                               ref, rtol=1e-4)
    far = float(kde_kl(p[:200] + 20.0, q[:250], 0.1, chunk_size=64))
    assert np.isfinite(far) and far > 1e3  # disjoint supports: huge but finite (log-sum-exp)


def test_kde_kl_groups_are_each_groups_own_kl():
    """``kde_kl_groups``: the whole set's KL is ``kde_kl``'s, and group g's is ``kde_kl`` of
    group g's samples alone (same q, so the same normalisation); an empty group reads count 0,
    masked samples belong to no group."""
    p, q = gaussian_samples(3, 300)
    p = p.at[200:].add(jnp.array([6.0, 0.0]))  # group 1: far outside q
    groups = jnp.where(jnp.arange(300) < 200, 0, 1)
    fn = jax.jit(cur.kde_kl_groups, static_argnames=("n_groups", "chunk_size"))
    kl, group_kl, count = fn(p, q, groups, n_groups=3, bandwidth=0.2, chunk_size=64)
    np.testing.assert_allclose(float(kl), float(kde_kl(p, q, 0.2)), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(group_kl[:2]),
                               [float(kde_kl(p[:200], q, 0.2)), float(kde_kl(p[200:], q, 0.2))],
                               rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(count), [200, 100, 0])
    assert float(group_kl[2]) == 0.0
    assert float(group_kl[1]) > float(kl) + 5 > float(group_kl[0]) + 5  # the far group dominates
    mask = jnp.arange(300) < 250  # the last 50 of group 1 left out
    kl_m, group_kl_m, count_m = fn(p, q, groups, n_groups=3, bandwidth=0.2, mask_p=mask,
                                   chunk_size=64)
    np.testing.assert_array_equal(np.asarray(count_m), [200, 50, 0])
    np.testing.assert_allclose(float(group_kl_m[1]), float(kde_kl(p[200:250], q, 0.2)), rtol=1e-5)
    np.testing.assert_allclose(float(kl_m), float(kde_kl(p[:250], q, 0.2)), rtol=1e-5)
    with pytest.raises(ValueError, match="groups"):
        cur.kde_kl_groups(p, q, groups[:10], 2)
    with pytest.raises(ValueError, match="n_groups"):
        cur.kde_kl_groups(p, q, groups, 0)


def test_kde_kl_by_goal_groups_by_nearest_goal_and_keeps_the_largest():
    """``kde_kl_by_goal``: samples grouped by the goal nearest their x-y; the largest KL is
    over the goals that have samples (goal 2 has none), the whole set's KL is ``kde_kl``'s."""
    p, q = gaussian_samples(3, 300)
    p = p.at[200:].add(jnp.array([6.0, 0.0]))
    goals_xy = np.array([[0.0, 0.0], [6.0, 0.0], [-50.0, 0.0]], np.float32)
    p_xy = jnp.where(jnp.arange(300)[:, None] < 200, jnp.array([0.4, -0.3]), jnp.array([5.2, 0.9]))
    kl, largest = cur.kde_kl_by_goal(p, q, p_xy, goals_xy, 0.2)
    np.testing.assert_allclose(float(kl), float(kde_kl(p, q, 0.2)), rtol=1e-5)
    np.testing.assert_allclose(float(largest), float(kde_kl(p[200:], q, 0.2)), rtol=1e-5)
    with pytest.raises(ValueError, match="goals_xy"):
        cur.kde_kl_by_goal(p, q, p_xy, goals_xy[:, :1], 0.2)


def test_mixture_alpha_limits():
    a = cur.mixture_alpha
    assert float(a(0.0, -20.0, 1.0)) == 1.0  # covered: final goal always
    assert float(a(21.0, -20.0, 1.0)) == 1.0  # boundary beta + kappa KL = 1
    np.testing.assert_allclose(float(a(30.0, -20.0, 1.0)), 0.1, rtol=1e-6)
    assert 0.0 < float(a(1e9, -3.0, 2e-3)) < 1e-5  # disjoint supports: alpha -> 0
    betas = jnp.array([-20.0, -3.0])
    alphas = jax.vmap(a, in_axes=(None, 0, None))(jnp.asarray(10.0), betas, 1.0)  # traced beta
    np.testing.assert_allclose(alphas, [1.0, 1 / 7], rtol=1e-6)


def test_noisy_state_goals_keep_a_goal_the_noise_puts_in_a_wall_only_when_asked():
    import envs_mjx
    from cqm_jax.trainer import noisy_state_goals

    env = envs_mjx.make("PointNMaze", physics=False)  # the state env has the free-space test
    goals = jnp.zeros((3, 6)).at[:, 2].set(0.3)  # at the start cell, heading 0.3
    noise = jnp.asarray([[4.0, 0.0],     # into the next free cell
                         [0.0, 4.0],     # into the wall above the start (N maze: (0, 4))
                         [-5.0, 0.0]])   # out through the left border wall
    free = np.asarray(env.in_free_space(noise))
    np.testing.assert_array_equal(free, [True, False, False])
    on = np.asarray(jax.jit(noisy_state_goals, static_argnums=0)(env, goals, noise, 1.0))
    off = np.asarray(jax.jit(noisy_state_goals, static_argnums=0)(env, goals, noise, 0.0))
    np.testing.assert_allclose(off[:, :2], np.asarray(noise))  # SPEC: moved wherever it lands
    np.testing.assert_allclose(on[0, :2], [4.0, 0.0])
    np.testing.assert_array_equal(on[1:], np.asarray(goals[1:]))  # kept, heading and all
    assert np.all(off[:, 2] == np.float32(0.3))  # the noise moves the x-y part only
