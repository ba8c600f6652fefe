"""VQ-VAE with an EMA codebook and code resampling (paper Sec. 4.1, Eq. 1-2, App. D.1).

``make_vqvae`` returns a ``VQVAE`` whose methods are pure functions of an explicit ``VQState``.

Input normalisation (ours; the paper does not say):
- ``normalizer="running"`` (state envs, default): per-dimension running mean/variance over every
  batch ``update`` has seen (Chan's parallel merge). The networks see z-normalised inputs and
  predict z-normalised outputs, but the reconstruction term keeps Eq. 2's raw-space geometry
  ``||psi(phi(o)) - o||^2``, divided by the total running variance ``sum_d var_d``: the loss is the
  fraction of variance left unexplained (1 = predicting the mean). So the x-y position, which
  spans the maze, weighs by its raw spread and tiny velocity noise does not claim codes, while the
  loss scale does not depend on the maze size.
- ``normalizer="fixed"``: ``(o - obs_shift) / obs_scale`` with caller-given arrays; the loss is
  the squared error summed over those normalised dimensions.
- ``encoder="conv"`` (64x64x3 uint8 images): pixels mapped to [-1, 1]; loss = mean squared error
  per pixel in that scale. Observations keep their image shape ``(..., H, W, C)``.
``decode_codes`` and ``reconstruct`` return raw observation units (pixels 0..255 for images).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from cqm_jax.config import ACTIVATION_DTYPES, CONV_IMPLS, resolve_conv_impl
from cqm_jax.networks import MLP, conv2d


class ConvEncoder(nn.Module):
    """64x64xC -> 4x4x128 by four stride-2 convolutions -> latent. ``conv_dtype``: the
    convolutions' computation dtype (parameters float32; the Dense runs in float32)."""
    out: int
    conv_dtype: Any = jnp.float32
    conv_impl: str = "xla"  # nn.Conv, or networks.MatmulConv (the same parameters)

    @nn.compact
    def __call__(self, x):
        x = x.astype(self.conv_dtype)
        for i, ch in enumerate((32, 64, 64, 128)):
            x = nn.relu(conv2d(self.conv_impl, ch, (4, 4), (2, 2), self.conv_dtype,
                               name=f"Conv_{i}")(x))
        return nn.Dense(self.out)(x.astype(jnp.float32).reshape(x.shape[:-3] + (-1,)))


def depth_to_space(x, r: int = 2):
    """(..., H, W, r*r*C) -> (..., r*H, r*W, C): each input pixel's channels fill an r x r block."""
    *lead, h, w, c = x.shape
    x = x.reshape(*lead, h, w, r, r, c // (r * r))
    x = jnp.moveaxis(x, -3, -4)  # (..., h, w, r_row, r_col, C) -> (..., h, r_row, w, r_col, C)
    return x.reshape(*lead, h * r, w * r, c // (r * r))


class ConvDecoder(nn.Module):
    """latent -> (H/16)x(W/16)x128 -> four stride-2 upsamplings -> HxWxC.

    ``upsample="transpose"``: 4x4 transposed convolutions (the encoder's mirror).
    ``upsample="subpixel"`` (ours; the trainer's default for images since session 35, its
    ``vq_upsample``; 3.8x faster for one member on an H200): each upsampling is a 3x3 convolution to
    4x the channels followed by ``depth_to_space`` (sub-pixel convolution, Shi et al. 2016): every
    output pixel sees the same 2x2-input neighbourhood a 4x4 stride-2 transposed convolution
    gives it (and more), without the zero-dilated input that transposed convolutions and their
    gradients run on.
    ``conv_dtype``: the (transposed) convolutions' computation dtype (parameters float32; the
    Dense runs in float32 and the output is cast back to float32).
    """
    image_shape: tuple[int, int, int]
    upsample: str = "transpose"
    conv_dtype: Any = jnp.float32
    conv_impl: str = "xla"  # the sub-pixel path's convolutions (transposed ones are nn's)

    @nn.compact
    def __call__(self, z):
        h, w, c = self.image_shape
        x = nn.relu(nn.Dense((h // 16) * (w // 16) * 128)(z))
        x = x.reshape(z.shape[:-1] + (h // 16, w // 16, 128)).astype(self.conv_dtype)
        for i, ch in enumerate((64, 64, 32, c)):
            if self.upsample == "transpose":
                x = nn.ConvTranspose(ch, (4, 4), strides=(2, 2), padding="SAME",
                                     dtype=self.conv_dtype)(x)
            else:
                x = depth_to_space(conv2d(self.conv_impl, 4 * ch, (3, 3), (1, 1),
                                          self.conv_dtype, name=f"Conv_{i}")(x), 2)
            if i < 3:
                x = nn.relu(x)
        return x.astype(jnp.float32)


@struct.dataclass
class VQState:
    params: Any  # {"enc": ..., "dec": ...}
    opt_state: Any  # optax.scale_by_adam state of params
    codebook: jax.Array  # (K, D) embeddings e_i
    ema_count: jax.Array  # (K,) EMA of assignment counts
    ema_sum: jax.Array  # (K, D) EMA of summed encoder outputs
    usage: jax.Array  # (K,) assignments since the last resample_dead_codes
    obs_mean: jax.Array  # (obs_size,) running mean (normalizer "running")
    obs_var: jax.Array  # (obs_size,) running variance
    obs_count: jax.Array  # () observations merged into the running stats
    step: jax.Array  # () int32 update count


@dataclasses.dataclass(frozen=True)
class VQVAE:
    """Static config plus pure functions; build with ``make_vqvae``."""
    obs_shape: tuple[int, ...]
    num_codes: int
    code_dim: int
    decay: float
    eps: float
    commitment: float
    normalizer: str
    encoder_net: nn.Module
    decoder_net: nn.Module
    obs_shift: Any
    obs_scale: Any
    min_std: float

    # --- normalisation ------------------------------------------------------------------
    def _std(self, state):
        return jnp.sqrt(jnp.maximum(state.obs_var, self.min_std ** 2))

    def _normalize(self, state, obs):
        obs = obs.astype(jnp.float32)
        if self.normalizer == "running":
            return (obs - state.obs_mean) / self._std(state)
        return (obs - self.obs_shift) / self.obs_scale

    def _denormalize(self, state, x):
        if self.normalizer == "running":
            return x * self._std(state) + state.obs_mean
        return x * self.obs_scale + self.obs_shift

    def _merge_stats(self, state, obs, mask=None):
        """Chan's merge of the batch's mean/variance (of the rows ``mask`` marks) into the
        running statistics; a batch with no marked row leaves them as they are."""
        x = obs.reshape(-1, obs.shape[-1]).astype(jnp.float32)
        if mask is None:
            nb, mb, vb = jnp.asarray(x.shape[0], jnp.float32), jnp.mean(x, 0), jnp.var(x, 0)
        else:
            w = mask.reshape(-1).astype(jnp.float32)[:, None]
            nb = jnp.sum(w)
            mb = jnp.sum(x * w, 0) / jnp.maximum(nb, 1.0)
            vb = jnp.sum(((x - mb) ** 2) * w, 0) / jnp.maximum(nb, 1.0)
        n = state.obs_count + nb
        safe_n = jnp.maximum(n, 1.0)
        delta = mb - state.obs_mean
        mean = state.obs_mean + delta * nb / safe_n
        m2 = state.obs_var * state.obs_count + vb * nb + delta ** 2 * state.obs_count * nb / safe_n
        if mask is None:
            return state.replace(obs_mean=mean, obs_var=m2 / safe_n, obs_count=n)
        some = nb > 0
        return state.replace(obs_mean=jnp.where(some, mean, state.obs_mean),
                             obs_var=jnp.where(some, m2 / safe_n, state.obs_var), obs_count=n)

    # --- pure API -----------------------------------------------------------------------
    def init(self, key: jax.Array) -> VQState:
        """Fresh state: networks, Adam state, codebook ~ N(0, 1), EMA counts 1 (so an unused
        code keeps its vector ``ema_sum / ema_count`` until the counts decay to ~eps)."""
        k_enc, k_dec, k_code = jax.random.split(key, 3)
        dummy = jnp.zeros((1,) + self.obs_shape, jnp.float32)
        params = {"enc": self.encoder_net.init(k_enc, dummy),
                  "dec": self.decoder_net.init(k_dec, jnp.zeros((1, self.code_dim)))}
        codebook = jax.random.normal(k_code, (self.num_codes, self.code_dim), jnp.float32)
        feat = self.obs_shape[-1]
        return VQState(params=params, opt_state=optax.scale_by_adam().init(params),
                       codebook=codebook, ema_count=jnp.ones((self.num_codes,), jnp.float32),
                       ema_sum=codebook, usage=jnp.zeros((self.num_codes,), jnp.float32),
                       obs_mean=jnp.zeros((feat,), jnp.float32),
                       obs_var=jnp.ones((feat,), jnp.float32),
                       obs_count=jnp.asarray(0.0, jnp.float32), step=jnp.asarray(0, jnp.int32))

    def _encode(self, params, state, obs):
        return self.encoder_net.apply(params["enc"], self._normalize(state, obs))

    def _nearest(self, codebook, z):
        # float32 at full precision: on GPUs the default f32 matmul runs on TF32 tensor cores
        # (10-bit mantissa), whose error in the expanded ||z||^2 - 2 z.e + ||e||^2 swamps the
        # gaps between nearby codes, so the assignment (and the resampling's d^2) would be
        # noise once encoder outputs cluster. The matmul is (B, D) x (D, K): cheap.
        cross = jnp.matmul(z, codebook.T, precision=jax.lax.Precision.HIGHEST)
        d2 = (jnp.sum(z ** 2, -1, keepdims=True) - 2 * cross
              + jnp.sum(codebook ** 2, -1))
        return jnp.argmin(d2, -1).astype(jnp.int32), jnp.maximum(jnp.min(d2, -1), 0.0)

    def encode(self, state: VQState, obs: jax.Array) -> jax.Array:
        """z_e = phi(o): (..., D)."""
        return self._encode(state.params, state, obs)

    def quantize(self, state: VQState, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Eq. 1: c = argmin_j ||z_e - e_j||, z_q = e_c. Returns (codes (...,), z_q (..., D))."""
        idx, _ = self._nearest(state.codebook, self.encode(state, obs))
        return idx, state.codebook[idx]

    def _decode(self, state, z):
        return self._denormalize(state, self.decoder_net.apply(state.params["dec"], z))

    def decode_codes(self, state: VQState) -> jax.Array:
        """Landmarks l_j = psi(e_j) (Sec. 4.1), raw units: (K, *obs_shape)."""
        return self._decode(state, state.codebook)

    def reconstruct(self, state: VQState, obs: jax.Array) -> jax.Array:
        """psi(z_q(o)) in raw units."""
        return self._decode(state, self.quantize(state, obs)[1])

    def _recon_loss(self, state, x, x_hat):
        err = (x_hat - x) ** 2
        if self.normalizer == "running":  # raw-space error over total variance (see module doc)
            var = self._std(state) ** 2
            return jnp.mean(jnp.sum(err * var, -1)) / jnp.sum(var)
        if self.normalizer == "image":
            return jnp.mean(err)
        return jnp.mean(jnp.sum(err, -1))

    def update(self, state: VQState, obs_batch: jax.Array, lr: float | jax.Array):
        """One step of Eq. 2 (Alg. 1 line 27).

        Encoder/decoder: reconstruction + ``commitment * ||z_e - sg(e)||^2`` with the
        straight-through estimator, Adam scaled by ``-lr`` (``lr`` may be traced). Codebook
        (the ``||sg(z_e) - e||^2`` term): EMA of counts and sums with decay, Laplace-smoothed
        counts ``(N_i + eps) / (n + K eps) * n``. ``usage`` accumulates assignments.
        """
        if obs_batch.shape[1:] != self.obs_shape:
            raise ValueError(f"obs_batch must be (B, {self.obs_shape}), got {obs_batch.shape}")
        if self.normalizer == "running":
            state = self._merge_stats(state, obs_batch)
        x = self._normalize(state, obs_batch)
        codebook = state.codebook

        def loss_fn(params):
            z_e = self.encoder_net.apply(params["enc"], x)
            idx, _ = self._nearest(codebook, jax.lax.stop_gradient(z_e))
            z_q = codebook[idx]
            z_st = z_e + jax.lax.stop_gradient(z_q - z_e)
            x_hat = self.decoder_net.apply(params["dec"], z_st)
            recon = self._recon_loss(state, x, x_hat)
            commit = jnp.mean(jnp.sum((z_e - z_q) ** 2, -1))
            return recon + self.commitment * commit, (recon, commit, z_e, idx)

        (loss, (recon, commit, z_e, idx)), grads = jax.value_and_grad(
            loss_fn, has_aux=True)(state.params)
        upd, opt_state = optax.scale_by_adam().update(grads, state.opt_state, state.params)
        params = jax.tree.map(lambda p, u: p - lr * u, state.params, upd)

        onehot = jax.nn.one_hot(idx, self.num_codes, dtype=jnp.float32)  # (B, K)
        counts = jnp.sum(onehot, 0)
        ema_count = self.decay * state.ema_count + (1 - self.decay) * counts
        ema_sum = self.decay * state.ema_sum + (1 - self.decay) * (onehot.T @ z_e)
        n = jnp.sum(ema_count)
        smoothed = (ema_count + self.eps) / (n + self.num_codes * self.eps) * n
        probs = counts / jnp.sum(counts)
        metrics = {"loss": loss, "recon": recon, "commit": commit,
                   "perplexity": jnp.exp(-jnp.sum(probs * jnp.log(probs + 1e-10))),
                   "active_codes": jnp.sum(counts > 0)}
        new = state.replace(params=params, opt_state=opt_state,
                            codebook=ema_sum / smoothed[:, None], ema_count=ema_count,
                            ema_sum=ema_sum, usage=state.usage + counts, step=state.step + 1)
        return new, metrics

    def update_steps(self, state: VQState, key: jax.Array, n: int, draw_batch, lr,
                     resample_every: int = 0, draw_recent=None,
                     resample_key: jax.Array | None = None):
        """``n`` updates (``lax.scan``), update i on ``draw_batch(split(key, n)[i])``; returns
        ``(state, per-update metrics)``. ``resample_every`` > 0 (static): after every
        ``resample_every``-th update but the last, ``resample_dead_codes`` on
        ``draw_recent(k)`` (keys from ``resample_key``); 0 runs the updates alone (the same
        operations as before the option)."""
        keys = jax.random.split(key, n)
        if not resample_every:
            return jax.lax.scan(lambda s, k: self.update(s, draw_batch(k), lr), state, keys)
        if draw_recent is None or resample_key is None:
            raise ValueError("resample_every > 0 needs draw_recent and resample_key")

        def step(s, xs):
            i, k, k_res = xs
            s, met = self.update(s, draw_batch(k), lr)
            k_obs, k_draw = jax.random.split(k_res)
            due = ((i + 1) % resample_every == 0) & (i + 1 < n)
            s = jax.lax.cond(due, lambda v: self.resample_dead_codes(v, draw_recent(k_obs), k_draw),
                             lambda v: v, s)
            return s, met
        return jax.lax.scan(step, state, (jnp.arange(n), keys, jax.random.split(resample_key, n)))

    def init_codebook_from_data(self, state: VQState, obs: jax.Array, key: jax.Array,
                                obs_mask: jax.Array | None = None) -> VQState:
        """Data-dependent codebook initialisation (ours; the paper does not say how its codebook
        starts): merge ``obs`` into the running input statistics (``normalizer="running"``),
        then set the K codes to phi(o) of K of the observations drawn uniformly without
        replacement (Gumbel top-k over the valid rows of ``obs_mask``; a row equal to an earlier
        one, as a sample drawn with replacement has, counts once; with fewer distinct valid rows
        than K the draws repeat). EMA counts restart at 1 with sums equal to the codes, and
        ``usage`` is reset; network parameters and the Adam state are untouched. With no valid
        row the state comes back unchanged.

        Why: from ``init``'s N(0, 1) codebook (norm ~ sqrt(D)) an untrained encoder's outputs,
        all near 0, share one nearest code (the one of least norm), so the first updates train
        a one-code VQ, whose commitment term contracts the encoder onto that code; resampling
        later redraws codes around a collapsed encoder (an AntUMaze seed on an H200 used one
        code for a whole run, ``benchmarks/results/antumaze_h200_session7``).
        """
        n = obs.shape[0]
        if obs.shape[1:] != self.obs_shape:
            raise ValueError(f"obs must be (N, {self.obs_shape}), got {obs.shape}")
        valid = jnp.ones((n,), bool) if obs_mask is None else obs_mask.astype(bool)
        k_proj, k_draw = jax.random.split(key)
        # repeats: equal rows have equal random projections (distinct ones almost never do);
        # after sorting, a row whose projection equals its predecessor's is a repeat
        flat = obs.reshape(n, -1).astype(jnp.float32)
        proj = jnp.matmul(flat, jax.random.normal(k_proj, (flat.shape[1],)),
                          precision=jax.lax.Precision.HIGHEST)
        proj = jnp.where(valid, proj, jnp.inf)
        order = jnp.argsort(proj)
        sorted_proj = proj[order]
        repeat_sorted = jnp.concatenate([jnp.zeros((1,), bool), sorted_proj[1:] == sorted_proj[:-1]])
        distinct = valid & ~jnp.zeros((n,), bool).at[order].set(repeat_sorted)
        new = state
        if self.normalizer == "running":  # the valid rows only (a partly filled buffer pads)
            new = self._merge_stats(new, obs, valid)
        z = self.encode(new, obs)  # (N, D)
        k = self.num_codes
        logits = jnp.where(distinct, 0.0, -jnp.inf)
        draws = jax.lax.top_k(logits + jax.random.gumbel(k_draw, (n,)), min(k, n))[1]
        n_distinct = jnp.maximum(jnp.sum(distinct), 1)
        # with fewer distinct valid rows than codes, cycle over those draws (they come first)
        pick = draws[jnp.mod(jnp.arange(k), jnp.minimum(n_distinct, draws.shape[0]))]
        codebook = z[pick]
        new = new.replace(codebook=codebook, ema_sum=codebook,
                          ema_count=jnp.ones_like(state.ema_count),
                          usage=jnp.zeros_like(state.usage))
        return jax.tree.map(lambda a, b: jnp.where(jnp.any(valid), a, b), new, state)

    def resample_dead_codes(self, state: VQState, recent_obs: jax.Array, key: jax.Array,
                            obs_mask: jax.Array | None = None,
                            usage: jax.Array | None = None) -> VQState:
        """Code resampling (App. D.1, Kaiser et al. 2018): every code with zero usage since the
        last call is re-initialised to phi(o) of a recent observation drawn with probability
        ``d_q^2(phi(o)) / sum_o d_q^2(phi(o))`` (squared distance to the nearest code), without
        replacement (Gumbel top-k). ``usage`` overrides ``state.usage`` (e.g. rollout visit
        counts); ``obs_mask`` marks valid rows of a partly filled buffer. Usage is reset.
        """
        k, n = self.num_codes, recent_obs.shape[0]
        z = self.encode(state, recent_obs)  # (N, D)
        _, d2 = self._nearest(state.codebook, z)
        valid = jnp.ones((n,), bool) if obs_mask is None else obs_mask.astype(bool)
        logits = jnp.where(valid & (d2 > 0), jnp.log(jnp.maximum(d2, 1e-30)), -jnp.inf)
        logits = jnp.where(jnp.any(jnp.isfinite(logits)), logits, jnp.where(valid, 0.0, -jnp.inf))
        draws = jax.lax.top_k(logits + jax.random.gumbel(key, (n,)), min(k, n))[1]
        used = state.usage if usage is None else usage
        dead = (used <= 0) & jnp.any(valid)
        rank = jnp.cumsum(dead) - 1
        new_vec = z[draws[jnp.mod(rank, draws.shape[0])]]  # (K, D)
        codebook = jnp.where(dead[:, None], new_vec, state.codebook)
        ema_count = jnp.where(dead, 1.0, state.ema_count)
        ema_sum = jnp.where(dead[:, None], new_vec, state.ema_sum)
        return state.replace(codebook=codebook, ema_count=ema_count, ema_sum=ema_sum,
                             usage=jnp.zeros_like(state.usage))


def make_vqvae(obs_size: int, num_codes: int = 128, code_dim: int = 64,
               hidden: Sequence[int] = (256, 256), decay: float = 0.99, eps: float = 1e-5,
               commitment: float = 0.25, encoder: str = "mlp",
               image_shape: tuple[int, int, int] | None = None,
               normalizer: str = "running", obs_shift=None, obs_scale=None,
               min_std: float = 1e-3, upsample: str = "transpose",
               conv_dtype: str = "float32", conv_impl: str = "auto") -> VQVAE:
    """Build a VQ-VAE (Sec. 4.1): k = ``num_codes`` codes of dim ``code_dim`` (paper: 128 x 64
    for states, latent 32 for images); MLP ``hidden`` layers or the small conv net, whose
    decoder upsamples by ``upsample`` (``ConvDecoder``) and whose convolutions compute in
    ``conv_dtype`` ("float32" or "bfloat16"; the codebook, distances and losses stay float32)
    and run as ``conv_impl`` ("xla": ``nn.Conv``; "matmul": ``networks.MatmulConv``, the same
    parameters, with the "subpixel" decoder only; "auto": "matmul" on a CPU backend with the
    sub-pixel decoder, else "xla", ``config.resolve_conv_impl``)."""
    for name, val in (("obs_size", obs_size), ("num_codes", num_codes), ("code_dim", code_dim)):
        if int(val) < 1:
            raise ValueError(f"{name} must be >= 1, got {val}")
    if upsample not in ("transpose", "subpixel"):
        raise ValueError(f"upsample must be 'transpose' or 'subpixel', got {upsample!r}")
    if conv_dtype not in ACTIVATION_DTYPES:
        raise ValueError("conv_dtype must be " + " or ".join(repr(d) for d in ACTIVATION_DTYPES)
                         + f", got {conv_dtype!r}")
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {conv_impl!r}")
    if conv_impl == "auto":
        conv_impl = resolve_conv_impl("auto") if upsample == "subpixel" else "xla"
    if conv_impl == "matmul" and encoder == "conv" and upsample != "subpixel":
        raise ValueError(f"conv_impl 'matmul' needs upsample 'subpixel' (transposed "
                         f"convolutions stay nn.ConvTranspose), got upsample {upsample!r}")
    if not 0.0 <= decay < 1.0:
        raise ValueError(f"decay must be in [0, 1), got {decay}")
    if eps <= 0 or commitment < 0:
        raise ValueError(f"eps must be > 0 and commitment >= 0, got eps={eps}, "
                         f"commitment={commitment}")
    if encoder == "mlp":
        if normalizer not in ("running", "fixed"):
            raise ValueError(f"normalizer must be 'running' or 'fixed', got {normalizer!r}")
        obs_shape = (int(obs_size),)
        enc, dec = MLP(tuple(hidden), code_dim), MLP(tuple(reversed(tuple(hidden))), obs_size)
    elif encoder == "conv":
        if (image_shape is None or len(image_shape) != 3 or image_shape[0] % 16
                or image_shape[1] % 16):
            raise ValueError(f"image_shape must be (H, W, C) with H, W multiples of 16, "
                             f"got {image_shape}")
        if int(np.prod(image_shape)) != obs_size:
            raise ValueError(f"obs_size {obs_size} != prod(image_shape {image_shape})")
        obs_shape, normalizer = tuple(int(s) for s in image_shape), "image"
        obs_shift, obs_scale = 127.5, 127.5
        cd = jnp.dtype(conv_dtype)
        enc = ConvEncoder(code_dim, cd, conv_impl)
        dec = ConvDecoder(obs_shape, upsample, cd, conv_impl)
    else:
        raise ValueError(f"encoder must be 'mlp' or 'conv', got {encoder!r}")
    if normalizer == "fixed":
        if obs_shift is None or obs_scale is None:
            raise ValueError("normalizer 'fixed' needs obs_shift and obs_scale")
        obs_shift = np.broadcast_to(np.asarray(obs_shift, np.float32), (obs_size,))
        obs_scale = np.broadcast_to(np.asarray(obs_scale, np.float32), (obs_size,))
        if np.any(obs_scale <= 0):
            raise ValueError(f"obs_scale must be > 0, got {obs_scale}")
    return VQVAE(obs_shape=obs_shape, num_codes=int(num_codes), code_dim=int(code_dim),
                 decay=float(decay), eps=float(eps), commitment=float(commitment),
                 normalizer=normalizer, encoder_net=enc, decoder_net=dec, obs_shift=obs_shift,
                 obs_scale=obs_scale, min_std=float(min_std))
