"""VQ-VAE on clustered toy data: reconstruction falls, resampling revives dead codes, every
cluster gets its own code; running normalisation, traced learning rate, conv variant."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cqm_jax.vqvae import depth_to_space, make_vqvae

from jaxpr_eqns import eqns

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


@pytest.mark.parametrize("upsample", ["subpixel", "transpose"])
def test_conv_variant_shapes_and_step(upsample):
    vq = make_vqvae(64 * 64 * 3, num_codes=8, code_dim=32, encoder="conv",
                    image_shape=(64, 64, 3), upsample=upsample)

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


def test_depth_to_space_fills_each_block_from_one_pixels_channels():
    x = jnp.arange(2 * 3 * 4 * 8, dtype=jnp.float32).reshape(2, 3, 4, 8)
    y = np.asarray(depth_to_space(x, 2))
    assert y.shape == (2, 6, 8, 2)
    xn = np.asarray(x)
    for a in range(2):
        for b in range(2):  # output pixel (2i + a, 2j + b), channel c = input channel (2a + b) * 2 + c
            np.testing.assert_array_equal(y[:, a::2, b::2, :], xn[..., (2 * a + b) * 2:(2 * a + b) * 2 + 2])


# the transposed decoder (an option, no preset's) learns in the slow run: on this CPU it
# compiles and runs as nn.Conv transposes, 29 s of the default run (session 45); its shapes and
# one update stay in test_conv_variant_shapes_and_step
@pytest.mark.parametrize("upsample,conv_dtype", [
    ("subpixel", "float32"), pytest.param("transpose", "float32", marks=pytest.mark.slow),
    ("subpixel", "bfloat16")])
def test_conv_decoders_learn_to_reconstruct(upsample, conv_dtype):
    """Both upsamplings, and the trainer's sub-pixel one with bfloat16 convolutions, fit four
    fixed 16x16 images from a data-initialised codebook: after 100 updates the reconstruction
    error (1 ~ untrained) is below the 0.50 at which a decoder that only outputs the images'
    mean stalls (measured: 0.29 subpixel, 0.32 transpose)."""
    vq = make_vqvae(16 * 16 * 3, num_codes=4, code_dim=8, encoder="conv", image_shape=(16, 16, 3),
                    upsample=upsample, conv_dtype=conv_dtype)
    yy, xx = np.mgrid[0:16, 0:16]
    zero = np.zeros_like(xx)
    imgs = np.stack([np.stack([(xx < 8) * 255, (yy < 8) * 255, zero], -1),
                     np.stack([zero, (xx >= 8) * 255, (yy >= 8) * 255], -1),
                     np.full((16, 16, 3), 200), np.stack([(xx + yy) * 8, xx * 16, yy * 16], -1)])
    imgs = jnp.asarray(np.clip(imgs, 0, 255), jnp.uint8)

    @jax.jit
    def fit(key):
        k_init, k_data = jax.random.split(key)
        state = vq.init_codebook_from_data(vq.init(k_init), imgs, k_data)

        def step(st, _):
            st, m = vq.update(st, imgs, 1e-3)
            return st, m["recon"]
        return jax.lax.scan(step, state, None, length=100)[1]

    recon = np.asarray(fit(jax.random.PRNGKey(0)))
    assert np.all(np.isfinite(recon))
    assert recon[-5:].mean() < 0.45 and recon[-5:].mean() < 0.7 * recon[0], (recon[0], recon[-5:])


def test_conv_dtype_bfloat16_runs_every_convolution_in_bfloat16():
    """conv_dtype bfloat16: each convolution of an update (encoder, decoder, forward and
    backward) takes bfloat16 operands, the rest (Dense layers, codebook distances) float32;
    the parameters are float32 with the float32 model's initial values, and the losses and the
    reconstruction come out float32."""
    imgs = jax.random.randint(jax.random.PRNGKey(1), (2, 16, 16, 3), 0, 256).astype(jnp.uint8)
    params, counts = {}, {}
    for name in ("float32", "bfloat16"):
        vq = make_vqvae(16 * 16 * 3, num_codes=4, code_dim=8, encoder="conv",
                        image_shape=(16, 16, 3), upsample="subpixel", conv_dtype=name,
                        conv_impl="xla")
        state = jax.jit(vq.init)(jax.random.PRNGKey(0))
        params[name] = state.params
        jaxpr = jax.make_jaxpr(lambda s: vq.update(s, imgs, 1e-3))(state)
        convs = [e for e in eqns(jaxpr) if e.primitive.name == "conv_general_dilated"]
        counts[name] = len(convs)
        assert all({v.aval.dtype for v in e.invars} == {jnp.dtype(name)} for e in convs), name
        dots = [e for e in eqns(jaxpr) if e.primitive.name == "dot_general"]
        assert dots and all(v.aval.dtype == jnp.float32 for e in dots for v in e.invars), name
        new, m = jax.jit(lambda s: vq.update(s, imgs, 1e-3))(state)
        assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(new.params))
        assert m["loss"].dtype == jnp.float32 and np.isfinite(float(m["loss"]))
        assert jax.jit(vq.reconstruct)(state, imgs).dtype == jnp.float32
    assert counts["float32"] == counts["bfloat16"] >= 8, counts  # 4 + 4 forward, and backward
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), params["float32"],
                 params["bfloat16"])


@pytest.mark.parametrize("kernel,stride,size", [(3, 1, 8), (3, 2, 8), (4, 2, 8), (3, 2, 7),
                                                (4, 2, 5)])
def test_matmul_conv_is_nn_conv(kernel, stride, size):
    """``MatmulConv`` has ``nn.Conv``'s parameters (same tree, same init under the same name)
    and computes its "SAME" convolution (odd sizes too), with leading batch dims, and the
    same gradients; it contains no convolution."""
    import flax.linen as nn

    from cqm_jax.networks import MatmulConv
    x = jax.random.normal(jax.random.PRNGKey(2), (2, 3, size, size, 5))
    ref, mm = (nn.Conv(6, (kernel, kernel), strides=(stride, stride), padding="SAME"),
               MatmulConv(6, (kernel, kernel), (stride, stride)))
    p_ref, p_mm = ref.init(jax.random.PRNGKey(0), x), mm.init(jax.random.PRNGKey(0), x)
    jax.tree.map(np.testing.assert_array_equal, p_ref, p_mm)
    p = jax.tree.map(lambda v: v + 0.1, p_ref)  # a non-zero bias as well
    np.testing.assert_allclose(mm.apply(p, x), ref.apply(p, x), rtol=2e-5, atol=2e-5)
    grad = lambda m: jax.grad(lambda q, y: jnp.sum(jnp.sin(m.apply(q, y))), (0, 1))(p, x)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4),
                 grad(mm), grad(ref))
    assert not [e for e in eqns(jax.make_jaxpr(lambda q: mm.apply(q, x))(p))
                if e.primitive.name == "conv_general_dilated"]


def test_vqvae_with_matmul_convs_is_the_nn_conv_vqvae_and_vmaps_without_grouped_convs():
    """``conv_impl="matmul"``: the same parameters and, to float rounding, the same update as
    "xla"; vmapped over members with their own kernels the "xla" update has grouped
    convolutions (one group per member, what made 4 members cost 9.5x one on an H200) and the
    "matmul" one has no convolution at all."""
    imgs = jax.random.randint(jax.random.PRNGKey(1), (2, 16, 16, 3), 0, 256).astype(jnp.uint8)
    out, jaxprs = {}, {}
    for impl in ("xla", "matmul"):
        vq = make_vqvae(16 * 16 * 3, num_codes=4, code_dim=8, encoder="conv",
                        image_shape=(16, 16, 3), upsample="subpixel", conv_impl=impl)
        state = jax.jit(vq.init)(jax.random.PRNGKey(0))  # jitted: eager dispatch is slower
        new, m = jax.jit(lambda s: vq.update(s, imgs, 1e-3))(state)
        out[impl] = (state.params, new.params, m["loss"], jax.jit(vq.reconstruct)(state, imgs))
        states = jax.eval_shape(jax.vmap(vq.init), jax.random.split(jax.random.PRNGKey(3), 3))
        jaxprs[impl] = jax.make_jaxpr(jax.vmap(lambda s: vq.update(s, imgs, 1e-3)))(states)
    jax.tree.map(np.testing.assert_array_equal, out["xla"][0], out["matmul"][0])
    for a, b in ((out["xla"][2], out["matmul"][2]), (out["xla"][3], out["matmul"][3])):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-3)  # loss; reconstruction in 0..255
    # Adam's first step is lr * g / |g| per parameter: where g is ~0 rounding moves it, so the
    # updated parameters agree to a fifth of the step (lr 1e-3), not to float rounding
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=0, atol=2e-4),
                 out["xla"][1], out["matmul"][1])
    groups = [e.params["feature_group_count"] * e.params["batch_group_count"]
              for e in eqns(jaxprs["xla"]) if e.primitive.name == "conv_general_dilated"]
    assert groups and max(groups) > 1, groups
    assert not [e for e in eqns(jaxprs["matmul"]) if e.primitive.name == "conv_general_dilated"]
    # bfloat16 convolutions as matmuls: the convs' dots take bfloat16 operands (4 + 4 forward)
    vq = make_vqvae(16 * 16 * 3, num_codes=4, code_dim=8, encoder="conv", image_shape=(16, 16, 3),
                    upsample="subpixel", conv_dtype="bfloat16", conv_impl="matmul")
    jaxpr = jax.make_jaxpr(lambda s: vq.update(s, imgs, 1e-3))(vq.init(jax.random.PRNGKey(0)))
    bf16_dots = [e for e in eqns(jaxpr) if e.primitive.name == "dot_general"
                 and {v.aval.dtype for v in e.invars} == {jnp.dtype("bfloat16")}]
    assert len(bf16_dots) >= 8, len(bf16_dots)
    # "auto": matmul on a CPU with the sub-pixel decoder, nn.Conv with the transposed one
    auto = lambda up: make_vqvae(768, encoder="conv", image_shape=(16, 16, 3), upsample=up)
    assert auto("subpixel").encoder_net.conv_impl == (
        "matmul" if jax.default_backend() == "cpu" else "xla")
    assert auto("transpose").encoder_net.conv_impl == "xla"
    with pytest.raises(ValueError, match="conv_impl 'matmul' needs upsample 'subpixel'"):
        make_vqvae(768, encoder="conv", image_shape=(16, 16, 3), upsample="transpose",
                   conv_impl="matmul")
    with pytest.raises(ValueError, match="conv_impl must be one of"):
        make_vqvae(768, encoder="conv", image_shape=(16, 16, 3), conv_impl="fft")


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="upsample must be 'transpose' or 'subpixel', got 'nearest'"):
        make_vqvae(12, encoder="conv", image_shape=(16, 16, 3), upsample="nearest")
    with pytest.raises(ValueError, match="conv_dtype must be 'float32' or 'bfloat16', got 'float16'"):
        make_vqvae(768, encoder="conv", image_shape=(16, 16, 3), conv_dtype="float16")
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


# ant-like observations: 29-d, a little x-y spread, many noisy velocity dims (raw variance
# dominated by them, as in random AntUMaze rollouts)
_ANT_SCALE = np.concatenate([[0.4, 0.4], np.full(13, 0.3), np.full(14, 1.5)]).astype(np.float32)
_ANT_SHIFT = np.concatenate([[0.0, 0.0, 0.75], np.zeros(26)]).astype(np.float32)
ANT_VQ = make_vqvae(29, num_codes=32, code_dim=64, hidden=(64, 64))


def ant_like(key, n):
    return jnp.asarray(_ANT_SHIFT) + jax.random.normal(key, (n, 29)) * jnp.asarray(_ANT_SCALE)


@jax.jit
def ant_train(state, key):
    def step(s, k):
        return ANT_VQ.update(s, ant_like(k, 256), 1e-3)
    return jax.lax.scan(step, state, jax.random.split(key, 60))


def test_init_codebook_from_data_draws_codes_from_encoder_outputs():
    """The codes become phi(o) of distinct observations, encoded after the observations' stats
    were merged into the running normaliser; masked rows are never drawn; no valid row leaves
    the codebook as it was; EMA counts restart at 1, usage at 0, the networks are untouched."""
    obs = ant_like(jax.random.key(0), 512)
    mask = jnp.arange(512) < 300
    state = ANT_VQ.init(jax.random.key(1))
    init = jax.jit(ANT_VQ.init_codebook_from_data)
    new = init(state, obs, jax.random.key(2), mask)
    np.testing.assert_allclose(np.asarray(new.obs_mean), np.asarray(obs[:300]).mean(0), atol=1e-5)
    np.testing.assert_allclose(np.asarray(new.obs_var), np.asarray(obs[:300]).var(0), rtol=1e-4)
    assert float(new.obs_count) == 300.0
    z = np.asarray(jax.jit(ANT_VQ.encode)(new, obs))
    cb = np.asarray(new.codebook)
    rows = [int(np.argmin(np.abs(z - c).max(1))) for c in cb]
    for c, r in zip(cb, rows):
        np.testing.assert_allclose(c, z[r], atol=1e-5)
    assert len(set(rows)) == ANT_VQ.num_codes and max(rows) < 300  # distinct, valid rows only
    np.testing.assert_array_equal(np.asarray(new.ema_sum), cb)
    assert np.all(np.asarray(new.ema_count) == 1.0) and np.all(np.asarray(new.usage) == 0.0)
    for a, b in zip(jax.tree.leaves(new.params), jax.tree.leaves(state.params)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a fresh VQ quantises these observations to few codes; the data-drawn codebook to all
    fresh = len(np.unique(np.asarray(jax.jit(ANT_VQ.quantize)(state, obs)[0])))
    drawn = len(np.unique(np.asarray(jax.jit(ANT_VQ.quantize)(new, obs[:300])[0])))
    assert drawn == ANT_VQ.num_codes > fresh
    empty = init(state, obs, jax.random.key(2), jnp.zeros(512, bool))
    for a, b in zip(jax.tree.leaves(empty), jax.tree.leaves(state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # a sample drawn with replacement: 40 distinct rows, each 10 times; every one of them is
    # drawn before any is drawn twice (32 codes, so 32 distinct codes)
    repeated = jnp.tile(obs[:40], (10, 1))[jax.random.permutation(jax.random.key(3), 400)]
    rep = init(state, repeated, jax.random.key(4))
    assert len(np.unique(np.asarray(rep.codebook), axis=0)) == ANT_VQ.num_codes
    few = init(state, repeated[:200], jax.random.key(5), jnp.isin(
        jnp.arange(200), jnp.flatnonzero(jnp.all(repeated[:200] == obs[0], 1))))
    assert len(np.unique(np.asarray(few.codebook), axis=0)) == 1  # one distinct valid row
    with pytest.raises(ValueError, match="obs must be"):
        ANT_VQ.init_codebook_from_data(state, obs[:, :6], jax.random.key(2))


def test_data_initialised_codebook_does_not_collapse_on_ant_like_data():
    """From N(0, 1) codes every seed's VQ collapses to one code within a few updates on
    ant-like data (every AntUMaze member used 1-2 codes in its first iteration on an H200 in
    session 7); from a data-drawn codebook several codes stay in use after 60 updates and the
    reconstruction is better."""
    for seed in range(3):
        state = ANT_VQ.init(jax.random.key(10 + seed))
        drawn = ANT_VQ.init_codebook_from_data(state, ant_like(jax.random.key(20 + seed), 1024),
                                               jax.random.key(30 + seed))
        _, m0 = ant_train(state, jax.random.key(seed))
        _, m1 = ant_train(drawn, jax.random.key(seed))
        a0, a1 = np.asarray(m0["active_codes"]), np.asarray(m1["active_codes"])
        assert a0[-10:].max() <= 2, a0
        assert a1[-10:].mean() >= 3, a1  # (isotropic noise: codes still thin out, slower)
        assert float(m1["recon"][-1]) < float(m0["recon"][-1])


def test_nearest_code_distances_use_full_float32_precision():
    """The code assignment's matmul asks for HIGHEST precision (the default runs on TF32
    tensor cores on GPUs, which blurs the distances between nearby codes)."""
    state = ANT_VQ.init(jax.random.key(0))
    jaxpr = jax.make_jaxpr(ANT_VQ.quantize)(state, ant_like(jax.random.key(1), 8))
    precisions = [e.params["precision"] for e in eqns(jaxpr) if e.primitive.name == "dot_general"]
    highest = jax.lax.Precision.HIGHEST
    assert any(p is not None and all(q == highest for q in p) for p in precisions), precisions


def test_update_steps_resamples_every_n_updates_but_not_after_the_last():
    """``VQVAE.update_steps``: 0 is the plain scan of updates; R > 0 resamples after updates
    R, 2R, ... but not after the last, so the usage left counts only the updates since the
    last resample (and the codebook differs)."""
    n, r, b = 10, 4, 64
    draw = lambda k: sample(k, b)[0]
    state = jax.jit(VQ.init)(jax.random.PRNGKey(0))
    key, k_res = jax.random.PRNGKey(1), jax.random.PRNGKey(2)

    @jax.jit
    def plain(s):
        return jax.lax.scan(lambda s, k: VQ.update(s, draw(k), 1e-3), s, jax.random.split(key, n))

    def run(every):
        return jax.jit(lambda s: VQ.update_steps(s, key, n, draw, 1e-3, every,
                                                 lambda k: sample(k, 512)[0], k_res))(state)

    (ref, ref_m), (zero, _), (on, on_m) = plain(state), run(0), run(r)
    for a, c in zip(jax.tree.leaves(ref), jax.tree.leaves(zero)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(c))
    np.testing.assert_array_equal(np.asarray(on_m["recon"])[:r], np.asarray(ref_m["recon"])[:r])
    # usage: the ref run's sums all n batches; the on run's only the n - 2r after update 2r
    assert float(jnp.sum(ref.usage)) == n * b
    assert float(jnp.sum(on.usage)) == (n - 2 * r) * b
    assert not np.allclose(np.asarray(on.codebook), np.asarray(ref.codebook))
    with pytest.raises(ValueError, match="draw_recent and resample_key"):
        VQ.update_steps(state, key, n, draw, 1e-3, resample_every=r)
