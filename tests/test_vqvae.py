"""VQ-VAE on clustered toy data: reconstruction falls, resampling revives dead codes, every
cluster gets its own code; running normalisation, traced learning rate, conv variant."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cqm_jax.vqvae import make_vqvae

C, K = 8, 16
_rng = np.random.default_rng(0)
# point-like observations: x-y spread over a maze, heading-ish and small velocity-ish dims
CENTERS = np.concatenate([_rng.uniform(-15, 15, (C, 2)), _rng.normal(0, 1, (C, 2)),
                          np.zeros((C, 2))], 1).astype(np.float32)
NOISE = np.array([0.3, 0.3, 0.1, 0.1, 0.05, 0.05], np.float32)
VQ = make_vqvae(6, num_codes=K, code_dim=8, hidden=(64, 64))


def sample(key, n):
    k1, k2 = jax.random.split(key)
    c = jax.random.randint(k1, (n,), 0, C)
    return jnp.asarray(CENTERS)[c] + jax.random.normal(k2, (n, 6)) * NOISE, c


@jax.jit
def train(state, key, lr):
    def step(s, k):
        return VQ.update(s, sample(k, 256)[0], lr)
    return jax.lax.scan(step, state, jax.random.split(key, 100))


@jax.jit
def resample(state, key):
    return VQ.resample_dead_codes(state, sample(key, 1024)[0], key)


def cluster_codes(state, x, c):
    codes = np.asarray(jax.jit(VQ.quantize)(state, x)[0])
    return [np.bincount(codes[c == i], minlength=K).argmax() for i in range(C)], codes


def test_vqvae_learns_clusters_and_resampling_revives_dead_codes():
    x, c = sample(jax.random.PRNGKey(99), 2000)
    c = np.asarray(c)
    state = jax.jit(VQ.init)(jax.random.PRNGKey(0))
    state, m = train(state, jax.random.PRNGKey(1), 1e-3)
    recon = np.asarray(m["recon"])
    assert recon[0] > 0.5 and recon[-1] < 0.3 * recon[0]  # fraction of variance unexplained
    _, codes_before = cluster_codes(state, x, c)
    dead = np.asarray(state.usage) == 0
    assert dead.sum() >= 4  # index collapse: most codes unused after random init

    z_recent = np.asarray(jax.jit(VQ.encode)(state, sample(jax.random.PRNGKey(2), 1024)[0]))
    revived = resample(state, jax.random.PRNGKey(2))
    cb_old, cb_new = np.asarray(state.codebook), np.asarray(revived.codebook)
    np.testing.assert_array_equal(cb_new[~dead], cb_old[~dead])  # live codes untouched
    for k in np.flatnonzero(dead):  # each dead code is now one of the recent encoder outputs
        assert np.min(np.abs(z_recent - cb_new[k]).max(1)) < 1e-5
    assert len({tuple(v) for v in cb_new[dead]}) == dead.sum()  # drawn without replacement
    assert np.all(np.asarray(revived.usage) == 0)

    state, _ = train(revived, jax.random.PRNGKey(3), 1e-3)
    state = resample(state, jax.random.PRNGKey(4))
    state, m = train(state, jax.random.PRNGKey(5), 1e-3)
    majority, codes_after = cluster_codes(state, x, c)
    assert len(set(majority)) == C  # every cluster gets its own code
    assert len(np.unique(codes_after)) > len(np.unique(codes_before))
    assert float(m["recon"][-1]) < 0.02
    landmarks = np.asarray(jax.jit(VQ.decode_codes)(state))
    assert landmarks.shape == (K, 6)
    for i in range(C):  # the cluster's code decodes to (near) the cluster centre, raw units
        np.testing.assert_allclose(landmarks[majority[i], :2], CENTERS[i, :2], atol=1.0)


def test_running_normalisation_and_traced_lr_under_vmap():
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    init = jax.jit(jax.vmap(VQ.init))
    states = init(keys)
    batches = [sample(jax.random.PRNGKey(10 + i), 128)[0] for i in range(3)]
    upd = jax.jit(jax.vmap(VQ.update, in_axes=(0, None, 0)))
    lrs = jnp.array([1e-3, 0.0])
    for b in batches:
        new, metrics = upd(states, b, lrs)
        if b is batches[0]:
            assert np.all(np.isfinite(np.asarray(metrics["loss"])))
        states = new
    allx = np.concatenate([np.asarray(b) for b in batches])
    np.testing.assert_allclose(np.asarray(states.obs_mean[0]), allx.mean(0), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(states.obs_var[1]), allx.var(0), rtol=1e-3, atol=1e-6)
    assert float(states.obs_count[0]) == len(allx)
    p0 = jax.tree.leaves(init(keys).params)
    p1 = jax.tree.leaves(states.params)
    assert any(not np.allclose(a[0], b[0]) for a, b in zip(p0, p1))  # lr 1e-3 moved seed 0
    assert all(np.allclose(a[1], b[1]) for a, b in zip(p0, p1))  # lr 0 left seed 1 as it was


def test_conv_variant_shapes_and_step():
    vq = make_vqvae(64 * 64 * 3, num_codes=8, code_dim=32, encoder="conv",
                    image_shape=(64, 64, 3))

    @jax.jit
    def run(key, imgs):
        state, m = vq.update(vq.init(key), imgs, 1e-3)
        return (state, m, vq.decode_codes(state), vq.quantize(state, imgs),
                vq.reconstruct(state, imgs))

    imgs = jax.random.randint(jax.random.PRNGKey(1), (2, 64, 64, 3), 0, 256).astype(jnp.uint8)
    state, m, landmarks, (codes, z_q), rec = run(jax.random.PRNGKey(0), imgs)
    assert np.isfinite(float(m["loss"])) and float(np.asarray(state.usage).sum()) == 2
    assert landmarks.shape == (8, 64, 64, 3) and rec.shape == (2, 64, 64, 3)
    assert codes.shape == (2,) and z_q.shape == (2, 32)
    # pixels were mapped to [-1, 1]: an untrained decoder's output stays near mid-grey
    assert 0.0 < float(jnp.mean(rec)) < 255.0


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="num_codes"):
        make_vqvae(6, num_codes=0)
    with pytest.raises(ValueError, match="encoder"):
        make_vqvae(6, encoder="resnet")
    with pytest.raises(ValueError, match="image_shape"):
        make_vqvae(10, encoder="conv", image_shape=(10, 1, 1))
    with pytest.raises(ValueError, match="obs_shift"):
        make_vqvae(6, normalizer="fixed")
    with pytest.raises(ValueError, match="obs_batch"):
        VQ.update(jax.eval_shape(VQ.init, jax.random.PRNGKey(0)), jnp.zeros((4, 5)), 1e-3)
