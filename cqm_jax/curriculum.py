"""Curriculum goal generation (paper Sec. 4.3): count-based uncertainty, Eq. 5, and the
final-goal mixture weight alpha of Eq. 6 from Gaussian-KDE KL divergences."""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class CurriculumState:
    counts: jax.Array  # (K,) N(l_i): visits of each VQ code since the last graph rebuild


def init_curriculum(num_codes: int) -> CurriculumState:
    if num_codes < 1:
        raise ValueError(f"num_codes must be >= 1, got {num_codes}")
    return CurriculumState(counts=jnp.zeros((num_codes,), jnp.float32))


def reset_counts(state: CurriculumState) -> CurriculumState:
    """Counts are re-initialised whenever the graph is rebuilt (Sec. 4.3)."""
    return state.replace(counts=jnp.zeros_like(state.counts))


def update_counts(state: CurriculumState, codes_idx: jax.Array,
                  mask: jax.Array | None = None) -> CurriculumState:
    """Add the codes of recently visited observations (any shape; ``mask`` same shape)."""
    codes = codes_idx.reshape(-1)
    w = jnp.ones(codes.shape, jnp.float32) if mask is None else mask.reshape(-1).astype(jnp.float32)
    return state.replace(counts=state.counts.at[codes].add(w, mode="drop"))


def uncertainty(state: CurriculumState, eps: float | jax.Array = 1e-3) -> jax.Array:
    """eta(l_i) = 1 / (mu(l_i) + eps), mu = N(l_i) / sum_j N(l_j) (Eq. 5's weight): (K,).

    With no counts at all mu is taken as 0 everywhere (all codes equally uncertain).
    ``eps`` is ours (the paper gives no value); it may be traced.
    """
    mu = state.counts / jnp.maximum(jnp.sum(state.counts), 1.0)
    return 1.0 / (mu + eps)


def node_uncertainty(state: CurriculumState, node_code: jax.Array,
                     eps: float | jax.Array = 1e-3) -> jax.Array:
    """eta for graph nodes via their VQ code (``GraphState.node_code``; -1 slots get 0)."""
    eta = uncertainty(state, eps)
    return jnp.where(node_code >= 0, eta[jnp.maximum(node_code, 0)], 0.0)


def sample_curriculum_goal(key: jax.Array, landmarks: jax.Array, node_mask: jax.Array,
                           dist_from_start: jax.Array, eta: jax.Array, top_k: int = 20,
                           reachable_only: bool | float | jax.Array = False):
    """Eq. 5: ``argmax_{l_i in L^top-k} eta(l_i) * u_i``, ``u_i ~ U(0, 1)``.

    ``L^top-k``: the ``top_k`` valid nodes with the largest TemporalDist^G from the start
    (``dist_from_start``, e.g. ``graph.geodesic_from_start``). ``reachable_only`` (traced ok,
    > 0.5 means on; ours) excludes nodes unreachable from the start (inf): an inf geodesic
    marks a landmark with no known route, often a code decoded off the explored area, but also
    a frontier node the graph has not linked yet. Off, as Eq. 5 reads, unreachable nodes count
    as the farthest (inf) and fill the top-k first. If no valid node qualifies, the pick is
    among all valid nodes by eta alone. Returns ``(goal_obs (obs,), idx ())``; ``idx = -1`` (goal =
    ``landmarks[0]``) when the graph has no valid node: use the final goal then.
    Note ``argmax eta_i u_i`` picks i with probability increasing in eta_i, but not
    proportional to it (two items: P(1) = 1 - eta_2 / (2 eta_1) for eta_1 >= eta_2).
    """
    n = landmarks.shape[0]
    if not 1 <= top_k <= n:
        raise ValueError(f"top_k must be in [1, {n}] (graph capacity), got {top_k}")
    node_mask = node_mask.astype(bool)
    only = jnp.asarray(reachable_only, jnp.float32) > 0.5
    d = jnp.where(jnp.isnan(dist_from_start), jnp.inf, dist_from_start)
    reach = node_mask & (jnp.isfinite(d) | ~only)
    k_top, k_all = jax.random.split(key)
    top_score, top_idx = jax.lax.top_k(jnp.where(reach, d, -jnp.inf), top_k)
    u = jax.random.uniform(k_top, (top_k,))
    weighted = jnp.where(top_score > -jnp.inf, eta[top_idx] * u, -jnp.inf)
    pick_top = top_idx[jnp.argmax(weighted)]
    weighted_all = jnp.where(node_mask, eta * jax.random.uniform(k_all, (n,)), -jnp.inf)
    pick = jnp.where(jnp.any(reach), pick_top, jnp.argmax(weighted_all))
    idx = jnp.where(jnp.any(node_mask), pick, -1).astype(jnp.int32)
    return landmarks[jnp.maximum(idx, 0)], idx


def _zstats(x, mask):
    w = mask.astype(jnp.float32)[:, None]
    cnt = jnp.maximum(jnp.sum(w), 1.0)
    mean = jnp.sum(x * w, 0) / cnt
    std = jnp.sqrt(jnp.sum(((x - mean) ** 2) * w, 0) / cnt)
    return mean, std + 1e-4  # MEGA's KernelDensityModule adds 1e-4 to the std


def _kde_logpdf(x, y, y_mask, bandwidth, chunk_size, x_group=None, y_group=None):
    """log of the Gaussian KDE of samples ``y`` (masked) at points ``x``: (N,). With groups
    (int (N,) and (M,)): at each x the KDE of the y samples of x's own group only."""
    d = x.shape[-1]
    inv = 1.0 / (2.0 * bandwidth ** 2)
    y_sq = jnp.sum(y ** 2, -1)
    const = -0.5 * d * jnp.log(2.0 * jnp.pi * bandwidth ** 2)

    def lse(xi, mask):
        d2 = jnp.maximum(jnp.sum(xi ** 2) + y_sq - 2.0 * jnp.dot(
            y, xi, precision=jax.lax.Precision.HIGHEST), 0.0)
        return jax.nn.logsumexp(jnp.where(mask, -d2 * inv, -jnp.inf))

    batch = min(chunk_size, x.shape[0])
    if x_group is None:
        logm = jnp.log(jnp.maximum(jnp.sum(y_mask), 1.0))
        return jax.lax.map(lambda xi: lse(xi, y_mask), x, batch_size=batch) - logm + const

    def one(args):
        xi, gi = args
        mask = y_mask & (y_group == gi)
        return lse(xi, mask) - jnp.log(jnp.maximum(jnp.sum(mask), 1.0))

    return jax.lax.map(one, (x, x_group), batch_size=batch) + const


def _check_samples(samples_p, samples_q):
    if samples_p.ndim != 2 or samples_q.ndim != 2 or samples_p.shape[1] != samples_q.shape[1]:
        raise ValueError(f"samples must be (N, d) and (M, d), got {samples_p.shape}, "
                         f"{samples_q.shape}")


def _kde_terms(samples_p, samples_q, bandwidth, mask_p, mask_q, chunk_size):
    """z-normalised p and q (by q's masked mean and std), masks, log q_kde at the p samples."""
    mask_p = jnp.ones(samples_p.shape[:1], bool) if mask_p is None else mask_p.astype(bool)
    mask_q = jnp.ones(samples_q.shape[:1], bool) if mask_q is None else mask_q.astype(bool)
    mean, std = _zstats(samples_q.astype(jnp.float32), mask_q)
    p = (samples_p.astype(jnp.float32) - mean) / std
    q = (samples_q.astype(jnp.float32) - mean) / std
    bandwidth = jnp.asarray(bandwidth, jnp.float32)
    log_q = _kde_logpdf(p, q, mask_q, bandwidth, chunk_size)
    return p, mask_p, bandwidth, log_q


def kde_kl(samples_p: jax.Array, samples_q: jax.Array, bandwidth: float | jax.Array = 0.1,
           mask_p: jax.Array | None = None, mask_q: jax.Array | None = None,
           chunk_size: int = 1024) -> jax.Array:
    """Monte-Carlo KL(p || q) of two Gaussian KDEs (Eq. 6's D_KL(p_gf || p_ag)).

    ``p``: final-goal samples, ``q``: achieved samples (recent buffer). Both are z-normalised
    by the masked mean and std of the q (achieved) samples (MEGA style; std + 1e-4), each KDE
    puts an isotropic Gaussian of std ``bandwidth`` (traced ok) on its samples, and
    ``KL = mean_{x ~ p samples} [log p_kde(x) - log q_kde(x)]`` (x includes its own kernel in
    p_kde, as sklearn's score_samples on training points does), by log-sum-exp. The (N, M)
    kernel matrix is evaluated ``chunk_size`` rows at a time with ``lax.map``.
    """
    _check_samples(samples_p, samples_q)
    p, mask_p, bandwidth, log_q = _kde_terms(samples_p, samples_q, bandwidth, mask_p, mask_q,
                                             chunk_size)
    log_p = _kde_logpdf(p, p, mask_p, bandwidth, chunk_size)
    w = mask_p.astype(jnp.float32)
    return jnp.sum(jnp.where(mask_p, log_p - log_q, 0.0)) / jnp.maximum(jnp.sum(w), 1.0)


def kde_kl_groups(samples_p: jax.Array, samples_q: jax.Array, groups: jax.Array, n_groups: int,
                  bandwidth: float | jax.Array = 0.1, mask_p: jax.Array | None = None,
                  mask_q: jax.Array | None = None, chunk_size: int = 1024):
    """:func:`kde_kl` of the whole p sample set and of each group of it, from one pass over q.

    ``groups``: int (N,) in [0, ``n_groups``), the group of each p sample (n-way mazes: the
    final goal it was placed at). Group g's KL is ``KL(p_g || q)`` with p_g the KDE of group
    g's samples alone (mean over them of log p_g - log q; the same normalisation, bandwidth and
    q). Returns ``(kl, group_kl (n_groups,), group_count (n_groups,))``: ``kl`` equals
    :func:`kde_kl`'s; a group with no samples has KL 0 and count 0.
    """
    _check_samples(samples_p, samples_q)
    if groups.shape != samples_p.shape[:1]:
        raise ValueError(f"groups: must be ({samples_p.shape[0]},), got {groups.shape}")
    if not (isinstance(n_groups, int) and n_groups > 0):
        raise ValueError(f"n_groups: must be a positive integer, got {n_groups!r}")
    p, mask_p, bandwidth, log_q = _kde_terms(samples_p, samples_q, bandwidth, mask_p, mask_q,
                                             chunk_size)
    groups = groups.astype(jnp.int32)
    log_p = _kde_logpdf(p, p, mask_p, bandwidth, chunk_size)
    log_pg = _kde_logpdf(p, p, mask_p, bandwidth, chunk_size, groups, groups)
    w = mask_p.astype(jnp.float32)
    kl = jnp.sum(jnp.where(mask_p, log_p - log_q, 0.0)) / jnp.maximum(jnp.sum(w), 1.0)
    member = mask_p[None, :] & (groups[None, :] == jnp.arange(n_groups)[:, None])  # (G, N)
    count = jnp.sum(member, 1).astype(jnp.float32)
    group_kl = jnp.sum(jnp.where(member, (log_pg - log_q)[None], 0.0), 1) / jnp.maximum(count, 1.0)
    return kl, group_kl, count


def kde_kl_by_goal(samples_p: jax.Array, samples_q: jax.Array, p_xy: jax.Array, goals_xy,
                   bandwidth: float | jax.Array = 0.1, chunk_size: int = 1024):
    """:func:`kde_kl_groups` with each p sample grouped by the final goal nearest its x-y
    ``p_xy`` (N, 2) among ``goals_xy`` (G, 2): returns ``(kl, largest)``, the whole set's KL
    and the largest KL of a goal that has samples (n-way mazes' ``alpha_per_goal``)."""
    goals_xy = jnp.asarray(goals_xy, jnp.float32)
    if goals_xy.ndim != 2 or goals_xy.shape[1] != 2:
        raise ValueError(f"goals_xy: must be (n_goals, 2), got {goals_xy.shape}")
    d2 = jnp.sum((p_xy[:, None, :] - goals_xy[None]) ** 2, -1)
    kl, group_kl, count = kde_kl_groups(samples_p, samples_q, jnp.argmin(d2, 1),
                                        goals_xy.shape[0], bandwidth, chunk_size=chunk_size)
    return kl, jnp.max(jnp.where(count > 0, group_kl, -jnp.inf))


def mixture_alpha(kl: jax.Array, beta: float | jax.Array, kappa: float | jax.Array) -> jax.Array:
    """Eq. 6's mixture weight ``alpha = 1 / max(beta + kappa * KL, 1)`` in (0, 1].

    Paper values (SPEC): beta/kappa = -20/1 (Point state envs), -3/2e-3 (Ant, -Viz). alpha = 1
    while beta + kappa KL <= 1, then decays as 1/(kappa KL). The "without goal convergence"
    ablation uses alpha = 0 instead (the trainer's switch).
    """
    return 1.0 / jnp.maximum(beta + kappa * kl, 1.0)
