"""Flax modules for the goal-conditioned agents (SPEC section 2, "Agent").

Every network takes the observation and the goal (itself a full observation, never an x-y goal
space) and works on any number of leading batch dimensions: `nn.Dense` acts on the last axis only.

- `MLP`: ReLU hidden layers, linear output.
- `DeterministicActor`: TD3's policy, `a = low + (tanh(f(o, g)) + 1) / 2 * (high - low)`.
- `TwinCritic`: two independent Q heads on `concat(o, g, a)` (TD3's clipped double Q, Fujimoto et
  al. 2018), run as one `nn.vmap` ensemble so both heads are a single batched matmul per layer.
- `TanhGaussianActor`: SAC's policy (Haarnoja et al. 2018), a diagonal Gaussian pushed through
  tanh, as a `distrax.Transformed` distribution in the *normalised* action space [-1, 1]^d (so its
  log-probabilities, and hence SAC's target entropy -d, do not depend on the env's action scale);
  the agent maps samples to [low, high] with `unnormalise_action`.
- `PixelEncoder` (image envs): uint8 images -> features, the DrQ / SAC-AE conv encoder (Yarats et
  al. 2021, 2019): 3x3 convolutions of `filters` channels with the given strides, then Dense,
  LayerNorm and tanh. Pixels become floats in [-0.5, 0.5] inside the network (buffers keep uint8).
- `EncodedTwinCritic` (image envs): a `PixelEncoder` and a `TwinCritic` on `(enc(o), enc(g), a)`;
  `encode` and `q` are separate methods so a caller can encode each image once and reuse the
  features for many pairs (landmark graphs) or for the actor (which reads them detached).
- `MatmulConv` (ours; ``conv_impl="matmul"``): `nn.Conv`'s "SAME" 2-D convolution with the same
  parameters, computed as strided slices and one matmul, so that `vmap` over members with
  their own kernels becomes a batched matmul instead of the grouped convolution XLA makes of a
  vmapped `nn.Conv` (9.5-14x one member's cost for 4 members on an H200, session 35).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import distrax
import flax.linen as nn
import jax
import jax.numpy as jnp

# Log-std range of SAC's Gaussian before the tanh (the usual SAC bounds).
LOG_STD_MIN = -5.0
LOG_STD_MAX = 2.0


def normalise_action(action, low, high):
    """Map an action from [low, high] to [-1, 1] (per dimension)."""
    centre, half = (high + low) / 2.0, (high - low) / 2.0
    return (action - centre) / half


def unnormalise_action(unit_action, low, high):
    """Map an action from [-1, 1] to [low, high] (per dimension)."""
    centre, half = (high + low) / 2.0, (high - low) / 2.0
    return centre + half * unit_action


@jax.custom_vjp
def _add_bias(y, bias):
    """``y + bias`` in ``y``'s dtype, whose bias cotangent is summed over the batch in float32
    (a bfloat16 ``reduce_sum`` of 1,024 rows, the transpose of the broadcast, would keep 8
    mantissa bits)."""
    return y + bias.astype(y.dtype)


def _add_bias_fwd(y, bias):
    return _add_bias(y, bias), None


def _add_bias_bwd(_, g):  # the bias is a float32 parameter (LowPrecisionDense)
    return g, jnp.sum(g, axis=tuple(range(g.ndim - 1)), dtype=jnp.float32)


_add_bias.defvjp(_add_bias_fwd, _add_bias_bwd)


class LowPrecisionDense(nn.Module):
    """``nn.Dense``'s parameters (float32 ``kernel`` lecun-normal, ``bias`` zeros, the same
    names, so the same initial values from the same key) computed in ``dtype``: inputs and
    kernel cast to it for the matmul (accumulation is the backend's: float32 on GPU tensor
    cores), the bias added in it, its gradient summed in float32 (``_add_bias``)."""

    features: int
    dtype: Any = jnp.bfloat16
    float32_inputs: bool = False  # matmul and bias in float32, only the result cast to dtype

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", nn.initializers.lecun_normal(),
                            (x.shape[-1], self.features), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
        if self.float32_inputs:  # one rounding: matmul and bias in float32, then the cast
            return _add_bias(jnp.dot(x.astype(jnp.float32), kernel), bias).astype(self.dtype)
        y = jnp.dot(x.astype(self.dtype), kernel.astype(self.dtype))
        return _add_bias(y, bias)


class MLP(nn.Module):
    """ReLU multilayer perceptron: `hidden` sizes, then a linear layer of `out_size` units.

    ``dtype`` (``jnp.float32`` or ``jnp.bfloat16``) is the dtype of the hidden activations
    (``LowPrecisionDense``): bfloat16 halves the bytes the large (B, 256) activations and
    their gradients move. The hidden layers after the first also multiply in it; the first
    multiplies in float32 and casts its result (its inputs are raw observations, goals and
    actions, which bfloat16 would round to steps of ~0.016 near 3); the output layer computes
    in float32 (Q values: a Q of -40 would have steps of 0.25 in bfloat16). Parameters stay
    float32 with the same names and initial values either way."""

    hidden: Sequence[int]
    out_size: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x):
        low = jnp.dtype(self.dtype) != jnp.dtype(jnp.float32)
        for i, width in enumerate(self.hidden):
            if low:
                x = nn.relu(LowPrecisionDense(width, self.dtype, float32_inputs=i == 0,
                                              name=f"Dense_{i}")(x))
            else:
                x = nn.relu(nn.Dense(width, name=f"Dense_{i}")(x))
        return nn.Dense(self.out_size, name=f"Dense_{len(self.hidden)}")(x.astype(jnp.float32))


class DeterministicActor(nn.Module):
    """TD3 policy pi(o, g): tanh output scaled to [action_low, action_high]."""

    hidden: Sequence[int]
    action_low: Sequence[float]
    action_high: Sequence[float]
    dtype: Any = jnp.float32  # hidden layers (MLP)

    @nn.compact
    def __call__(self, obs, goal):
        low = jnp.asarray(self.action_low, jnp.float32)
        high = jnp.asarray(self.action_high, jnp.float32)
        x = jnp.concatenate([obs, goal], axis=-1)
        unit = jnp.tanh(MLP(self.hidden, low.shape[0], self.dtype)(x))
        return unnormalise_action(unit, low, high)


class TwinCritic(nn.Module):
    """Two Q heads Q_1, Q_2 on concat(o, g, a); returns an array of shape (2, *batch)."""

    hidden: Sequence[int] = (256, 256, 256)
    dtype: Any = jnp.float32  # hidden layers (MLP)

    @nn.compact
    def __call__(self, obs, goal, action):
        x = jnp.concatenate([obs, goal, action], axis=-1)
        heads = nn.vmap(
            MLP,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=None,
            out_axes=0,
            axis_size=2,
        )(self.hidden, 1, self.dtype, name="VmapMLP_0")  # the name Agent._q1 reads
        return heads(x)[..., 0]


class TanhGaussianActor(nn.Module):
    """SAC policy: `distrax.Transformed(N(mu, diag(sigma^2)), Block(Tanh))` on [-1, 1]^d.

    `mu` and `log sigma` come from one MLP head; `log sigma` is squashed into
    [LOG_STD_MIN, LOG_STD_MAX] with a tanh (smooth bounds, as in many SAC implementations).
    """

    hidden: Sequence[int]
    action_size: int
    dtype: Any = jnp.float32  # hidden layers (MLP)

    @nn.compact
    def __call__(self, obs, goal) -> distrax.Distribution:
        x = jnp.concatenate([obs, goal], axis=-1)
        out = MLP(self.hidden, 2 * self.action_size, self.dtype)(x)
        mean, raw_log_std = jnp.split(out, 2, axis=-1)
        log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw_log_std) + 1.0)
        base = distrax.MultivariateNormalDiag(mean, jnp.exp(log_std))
        return distrax.Transformed(base, distrax.Block(distrax.Tanh(), ndims=1))

    @staticmethod
    def mode(dist: distrax.Transformed):
        """Deterministic action tanh(mu) of a distribution built by this module."""
        return jnp.tanh(dist.distribution.loc)


def same_pads(size: Sequence[int], kernel: Sequence[int], strides: Sequence[int]):
    """``lax``'s "SAME" padding ((low, high) per spatial dim) and the output size."""
    pads = jax.lax.padtype_to_pads(tuple(size), tuple(kernel), tuple(strides), "SAME")
    out = tuple(-(-n // s) for n, s in zip(size, strides))
    return pads, out


def conv_as_matmul(x, kernel, strides: Sequence[int]):
    """``lax.conv_general_dilated(x, kernel, strides, "SAME")`` for NHWC ``x`` (B, H, W, Cin)
    and HWIO ``kernel`` (kh, kw, Cin, Cout): the kh * kw strided views of the padded input side
    by side on the channel axis (ordered (dy, dx, c), as ``kernel`` reshapes), times the kernel
    as one (kh * kw * Cin, Cout) matrix."""
    kh, kw, cin, cout = kernel.shape
    ((pt, pb), (pl, pr)), (ho, wo) = same_pads(x.shape[1:3], (kh, kw), strides)
    sh, sw = tuple(strides)
    xp = jnp.pad(x, ((0, 0), (pt, pb), (pl, pr), (0, 0)))
    b = x.shape[0]
    views = [jax.lax.slice(xp, (0, dy, dx, 0), (b, dy + (ho - 1) * sh + 1, dx + (wo - 1) * sw + 1,
                                                 cin), (1, sh, sw, 1))
             for dy in range(kh) for dx in range(kw)]
    patches = jnp.concatenate(views, axis=-1)  # (B, ho, wo, kh * kw * cin)
    return patches @ kernel.reshape(kh * kw * cin, cout)


class MatmulConv(nn.Module):
    """A 2-D "SAME" convolution with ``nn.Conv``'s parameters (``kernel`` (kh, kw, Cin, Cout),
    LeCun-normal; ``bias`` zeros; the same init for the same key and module name) and its dtype
    rule (inputs, kernel and bias cast to ``dtype``), computed by `conv_as_matmul`. Any number
    of leading batch dims (flattened for the convolution, as ``nn.Conv`` does)."""

    features: int
    kernel_size: Sequence[int]
    strides: Sequence[int] = (1, 1)
    dtype: Any = None
    kernel_init: Any = nn.initializers.lecun_normal()
    bias_init: Any = nn.initializers.zeros_init()

    @nn.compact
    def __call__(self, x):
        kernel = self.param("kernel", self.kernel_init,
                            tuple(self.kernel_size) + (x.shape[-1], self.features), jnp.float32)
        bias = self.param("bias", self.bias_init, (self.features,), jnp.float32)
        x, kernel, bias = nn.dtypes.promote_dtype(x, kernel, bias, dtype=self.dtype)
        lead = x.shape[:-3]
        y = conv_as_matmul(x.reshape((-1,) + x.shape[-3:]), kernel, tuple(self.strides))
        return (y + bias).reshape(lead + y.shape[1:])


def conv2d(impl: str, features: int, kernel_size, strides, dtype, name: str | None = None):
    """A "SAME" 2-D convolution layer: ``nn.Conv`` (``impl`` "xla") or `MatmulConv` ("matmul"),
    the same parameters either way (pass ``name`` to keep them under ``nn.Conv``'s auto name)."""
    if impl == "xla":
        return nn.Conv(features, tuple(kernel_size), strides=tuple(strides), padding="SAME",
                       dtype=dtype, name=name)
    if impl == "matmul":
        return MatmulConv(features, tuple(kernel_size), tuple(strides), dtype, name=name)
    raise ValueError(f"conv_impl must be 'xla' or 'matmul' here (resolve 'auto' first), "
                     f"got {impl!r}")


class PixelEncoder(nn.Module):
    """DrQ / SAC-AE style conv encoder: (..., H, W, C) uint8 -> (..., features) in [-1, 1].

    ``conv_dtype``: the convolutions' computation dtype (bfloat16: inputs, kernels and
    activations of the conv layers in bfloat16; parameters stay float32, and the flatten, the
    Dense, LayerNorm and tanh run in float32 on the convs' output cast back). ``conv_impl``:
    "xla" (``nn.Conv``) or "matmul" (`MatmulConv`, the same parameters)."""

    features: int = 50
    filters: int = 32
    strides: Sequence[int] = (2, 2, 2, 1)
    conv_dtype: Any = jnp.float32
    conv_impl: str = "xla"

    @nn.compact
    def __call__(self, images):
        x = (images.astype(jnp.float32) / 255.0 - 0.5).astype(self.conv_dtype)
        for i, s in enumerate(self.strides):
            x = nn.relu(conv2d(self.conv_impl, self.filters, (3, 3), (s, s), self.conv_dtype,
                               name=f"Conv_{i}")(x))
        x = x.astype(jnp.float32).reshape(x.shape[:-3] + (-1,))
        return jnp.tanh(nn.LayerNorm()(nn.Dense(self.features)(x)))


class EncodedTwinCritic(nn.Module):
    """Twin Q on images: ``q(encode(o), encode(g), a)``; ``__call__`` does both (for init)."""

    hidden: Sequence[int] = (256, 256, 256)
    features: int = 50
    filters: int = 32
    strides: Sequence[int] = (2, 2, 2, 1)
    dtype: Any = jnp.float32  # the Q heads' hidden layers
    conv_dtype: Any = jnp.float32  # the encoder's convolutions (PixelEncoder)
    conv_impl: str = "xla"  # the encoder's convolutions: nn.Conv or MatmulConv

    def setup(self):
        self.encoder = PixelEncoder(self.features, self.filters, tuple(self.strides),
                                    self.conv_dtype, self.conv_impl)
        self.heads = TwinCritic(tuple(self.hidden), self.dtype)

    def encode(self, images):
        return self.encoder(images)

    def q(self, feat_obs, feat_goal, action):
        return self.heads(feat_obs, feat_goal, action)

    def __call__(self, obs, goal, action):
        return self.q(self.encode(obs), self.encode(goal), action)
