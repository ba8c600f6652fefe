"""Goal-conditioned TD3 and SAC with a graph critic, as pure functions (SPEC section 2, "Agent").

`make_agent(kind, ...)` returns an `Agent` whose `init / act / update / temporal_distance` are pure
functions of an `AgentState` pytree: they jit, `lax.scan` and `vmap` over seeds and over the
float32 `hparams` dict (sweeps) with no retrace. Static: shapes, gamma, the update intervals.

All learning happens in the *normalised* action space [-1, 1]^d (`a_unit`); `act` returns actions
in [low, high]. Observations and goals go through one running mean/std normaliser (ours, as in
HER's baselines: (x - mean) / max(std, 1e-2), clipped to +-5); it starts at mean 0, std 1.
What feeds it is the traced 0/1 hparam ``norm_from_rollouts`` (ours):
- 1: `observe` merges every observation a training rollout collected, once, before that
  iteration's updates; the statistics are those of all data collected so far, each observation
  counted once (HER's baselines count each stored episode once, too).
- 0 (the only rule until session 11): every `update` merges its batch's `obs` after the
  gradient step. Replayed data are counted again at every step that samples them, so the first
  iteration's data weigh about H_K (the K-th harmonic number) times a batch of data after K
  iterations, the newest 1/K: the statistics lag the explored area (on AntUMaze, random-phase
  x-y std 0.45, so a goal 2.3 m from the start already clips at 5).
`normalize_obs=False` turns it off.

Losses (B = batch, y clipped to [-1/(1-gamma), 0] since rewards are 0/-1 and there is no
termination: every transition bootstraps, unless the traced 0/1 ``agent_reach_terminal`` /
``graph_reach_terminal`` (ours; the first off by default, the second on since session 28) end
the agent's / the graph critic's target at a transition whose reward is 0, y = 0; on images
read o, g as features, see below):
- TD3 (Fujimoto et al. 2018) critic: `y = r + gamma * min_i Q'_i(o', clip(pi'(o', g) + eps), g)`,
  `eps = clip(N(0, policy_noise^2), +-noise_clip)` (in unit actions, i.e. scaled by a_max;
  noise_clip 0.5 is TD3's default, the paper does not give one);
  `L_Q = sum_i mean_B (Q_i(o, g, a) - y)^2`.
  TD3 actor: `L_pi = -mean_B Q_1(o, g, pi(o, g)) + action_l2 * mean_{B,d} pi(o, g)^2`.
- SAC (Haarnoja et al. 2018): `y = r + gamma * (min_i Q'_i(o', a', g) - alpha log pi(a'|o', g))`,
  `a' ~ pi(.|o', g)`; `L_pi = mean_B (alpha log pi(a|o, g) - min_i Q_i(o, g, a))`, `a ~ pi`;
  `L_alpha = -mean_B log_alpha * (log pi(a|o, g) + target_entropy)`, target_entropy =
  hparams["target_entropy"] * d (-d by default).
- Graph critic (paper Appendix D.3, after DHRL): a second twin critic trained on its own batch
  (the caller samples it with HER ratio 1.0) with the TD3 critic loss above, its target action
  from the agent's *target actor* (TD3: with the same smoothing noise; SAC: the tanh-mean of the
  target actor, no entropy term), so that Q counts steps and `TemporalDist` (paper Eq. 3) reads
  `d(o_i -> o_j) = log_gamma(1 + (1 - gamma) min_i Q^graph_i(o_i, pi(o_i, o_j), o_j))`.

Image observations (``image_shape`` set; ours, after DrQ / SAC-AE): each twin critic (agent and
graph) is an `EncodedTwinCritic`, a conv `PixelEncoder` plus the MLP heads on `(enc(o), enc(g), a)`;
each critic's TD loss trains its own encoder (the targets have target encoders, Polyak-averaged with
the rest). The actor has no encoder: it reads the *agent critic's* features, detached
(`stop_gradient`), so only the critic loss shapes them; the target actor reads the target critic's
features. Images stay uint8 up to the encoder (no running normaliser). `embed` gives one vector per
image (agent-critic features ++ graph-critic features) and `distance_from_embeddings` the
TemporalDist between embeddings, so all-pairs distances over N landmarks encode N images, not N^2.
``image_shift`` > 0 (ours, DrQ's random shift; default 0, off): every image an `update` reads
(observation, next observation and goal of both batches) is edge-padded by that many pixels
and cropped back at an offset drawn per image (`random_shift`); acting, embeddings and
distances read the images as they are.

Schedule per `update` call (one gradient step): critic and graph critic every step; actor (and
SAC's temperature) when `step % actor_every == 0` (`lax.cond`); Polyak targets
`theta' <- (1 - tau) theta' + tau theta` for actor, critic and graph critic when
`step % target_every == 0` (`lax.cond`). Under `vmap` over seeds the step counter is batched,
which makes both conds selects that do the work every step; callers pass an unbatched
``schedule_step`` (the trainer does) to keep them real branches.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from cqm_jax.config import ACTIVATION_DTYPES, CONV_IMPLS, resolve_conv_impl
from cqm_jax.networks import (
    MLP,
    DeterministicActor,
    EncodedTwinCritic,
    TanhGaussianActor,
    TwinCritic,
    normalise_action,
    unnormalise_action,
)

AGENT_KINDS = ("td3", "sac")
_COMMON_HPARAMS = {"actor_lr": 1e-4, "critic_lr": 1e-3, "tau": 0.005, "norm_from_rollouts": 1.0,
                   "graph_reach_terminal": 1.0, "agent_reach_terminal": 0.0}
_KIND_HPARAMS = {
    "td3": {"expl_noise": 0.1, "random_eps": 0.2, "policy_noise": 0.05, "noise_clip": 0.5,
            "action_l2": 0.01},
    "sac": {"alpha_lr": 3e-4, "target_entropy": -1.0},
}
_NORM_STD_MIN, _NORM_CLIP = 1e-2, 5.0
_TD_ARG_MIN = 1e-6  # floor of 1 + (1 - gamma) Q, so TemporalDist <= log(1e-6) / log(gamma)


def _check_kind(kind: str) -> None:
    if kind not in AGENT_KINDS:
        raise ValueError(f"kind must be one of {AGENT_KINDS}, got {kind!r}")


def default_agent_hparams(kind: str) -> dict:
    """The paper's values (SPEC section 2) as float32 scalars; SAC's alpha_lr (3e-4) and
    target_entropy (-1 per action dimension) and ``graph_reach_terminal`` 1 (the trainer's
    default, ``config.py`` says why) are ours."""
    _check_kind(kind)
    values = {**_COMMON_HPARAMS, **_KIND_HPARAMS[kind]}
    return {name: jnp.float32(v) for name, v in values.items()}


def check_agent_hparams(kind: str, hparams: dict) -> None:
    """Raise ValueError naming any hyperparameter `kind` needs that `hparams` lacks.

    Extra keys are allowed: the trainer keeps agent, HER and curriculum scalars in one dict.
    """
    _check_kind(kind)
    missing = sorted((set(_COMMON_HPARAMS) | set(_KIND_HPARAMS[kind])) - set(hparams))
    if missing:
        raise ValueError(f"hparams for kind={kind!r} lack {missing}")


@struct.dataclass
class NormState:
    count: jax.Array  # () float32
    mean: jax.Array  # (obs_size,)
    var: jax.Array  # (obs_size,)


@struct.dataclass
class AgentState:
    actor_params: Any
    critic_params: Any
    target_actor_params: Any  # TD3 target policy; for SAC used only by the graph critic target
    target_critic_params: Any
    graph_params: Any  # graph twin critic (TemporalDist)
    target_graph_params: Any
    actor_opt_state: Any  # optax.scale_by_adam states
    critic_opt_state: Any
    graph_opt_state: Any
    log_alpha: jax.Array  # () SAC log-temperature (unused by TD3)
    alpha_opt_state: Any
    norm: NormState
    step: jax.Array  # () int32, number of update calls so far


_ADAM = optax.scale_by_adam()


def _adam_step(params, grads, opt_state, lr):
    """Adam direction from optax, scaled by the (possibly traced) learning rate."""
    updates, opt_state = _ADAM.update(grads, opt_state, params)
    updates = jax.tree.map(lambda u: -lr * u, updates)
    return optax.apply_updates(params, updates), opt_state


def _stack(a, b):
    """Two pytrees of one structure as one with a leading axis of 2."""
    return jax.tree.map(lambda x, y: jnp.stack([x, y]), a, b)


def _unstack(t):
    return jax.tree.map(lambda x: x[0], t), jax.tree.map(lambda x: x[1], t)


def random_shift(key: jax.Array, images: jax.Array, pad: int) -> jax.Array:
    """DrQ's random shift (Kostrikov et al. 2020): each image of ``images`` (B, H, W, C) padded
    by ``pad`` pixels on every side with its edge pixels, then cropped back to (H, W) at an
    offset drawn uniformly from {0..2 pad}^2 for that image alone. Same dtype (uint8 stays uint8);
    ``pad`` 0 returns ``images``."""
    if pad == 0:
        return images
    b, h, w, c = images.shape
    padded = jnp.pad(images, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    offsets = jax.random.randint(key, (b, 2), 0, 2 * pad + 1)
    crop = lambda img, off: jax.lax.dynamic_slice(img, (off[0], off[1], 0), (h, w, c))
    return jax.vmap(crop)(padded, offsets)


def _twin_mse(q, target):
    """sum over the two heads of mean_B (Q_i - y)^2; q (2, B), target (B,)."""
    return jnp.sum(jnp.mean(jnp.square(q - target[None]), axis=-1))


@dataclasses.dataclass(frozen=True, eq=False)
class Agent:
    """A TD3 or SAC agent; build it with `make_agent`. Methods are pure functions."""

    kind: str
    obs_size: int
    action_size: int
    action_low: np.ndarray
    action_high: np.ndarray
    hidden: tuple
    gamma: float
    actor_every: int
    target_every: int
    init_alpha: float
    normalize_obs: bool
    actor: Any = dataclasses.field(repr=False)
    critic: Any = dataclasses.field(repr=False)
    image_shape: tuple | None = None  # (H, W, C) for image observations, None for vectors
    features: int = 0  # encoder features per critic (image observations)
    # vectors: run the agent critic's and the graph critic's TD steps (and their target Qs) as
    # one vmap over the two stacked critics (half the matmul launches; the same updates);
    # images: each (observation, goal) pair through an encoder in one call (`encode_pair`)
    fuse_critics: bool = True
    image_shift: int = 0  # images: DrQ random-shift pad of every image an update reads (0: off)

    @property
    def q_min(self) -> float:
        return -1.0 / (1.0 - self.gamma)

    # ---- helpers -----------------------------------------------------------------------------
    @property
    def is_image(self) -> bool:
        return self.image_shape is not None

    @property
    def embedding_size(self) -> int:
        """Length of `embed`'s vectors: the observation size, or 2 x features for images."""
        return 2 * self.features if self.is_image else self.obs_size

    def encode(self, critic_params, x):
        """Critic features of (normalised) observations: identity for vectors, the critic's
        `PixelEncoder` for images (``critic_params`` of the agent, graph or a target critic)."""
        if not self.is_image:
            return x
        return self.critic.apply(critic_params, x, method=EncodedTwinCritic.encode)

    def encode_pair(self, critic_params, x, y):
        """``(encode(x), encode(y))``; images with ``fuse_critics``: one encoder call on the two
        stacked when their shapes agree (one conv pass over 2B images launches half the kernels
        of two passes over B; each image's features are its own either way). On this 2-core
        CPU the stacked calls were slower (a TD3 update of the -Viz agent at batch 128, in a
        scan: 15.1-16.1 s against 9.9-10.1 s, ``benchmarks/results/agent_pair_speed_cpu.md``),
        hence off there by default."""
        if not self.is_image or not self.fuse_critics or x.shape != y.shape:
            return self.encode(critic_params, x), self.encode(critic_params, y)
        f = self.encode(critic_params, jnp.stack([x, y]))
        return f[0], f[1]

    def _actor_in(self, critic_params, x, y):
        """What the actor reads of an (observation, goal) pair: themselves, or the critic's
        features detached."""
        if not self.is_image:
            return x, y
        return jax.lax.stop_gradient(self.encode_pair(critic_params, x, y))

    def _q(self, critic_params, feat_o, feat_g, a):
        """Twin Q (2, ...) on critic features (for vectors: on the normalised observations)."""
        if not self.is_image:
            return self.critic.apply(critic_params, feat_o, feat_g, a)
        return self.critic.apply(critic_params, feat_o, feat_g, a, method=EncodedTwinCritic.q)

    def _q1(self, critic_params, feat_o, feat_g, a):
        """Q_1 alone (...,): ``_q(...)[0]`` without evaluating the second head. For vectors the
        first head's parameters (index 0 of the twin ensemble's stacked axis) run through a
        single ``MLP``: TD3's actor step reads only Q_1, and the batched twin matmul would
        carry a zero cotangent through the second head's backward pass. Images: ``_q[0]``."""
        if self.is_image:
            return self._q(critic_params, feat_o, feat_g, a)[0]
        head = jax.tree.map(lambda x: x[0], critic_params["params"]["VmapMLP_0"])
        mlp = MLP(self.critic.hidden, 1, self.critic.dtype)
        return mlp.apply({"params": head}, jnp.concatenate([feat_o, feat_g, a], axis=-1))[..., 0]

    def normalise_obs(self, norm: NormState, x):
        """(x - mean) / max(std, 1e-2) clipped to +-5 (identity when normalize_obs=False;
        images pass through as uint8, the encoder converts them)."""
        if self.is_image:
            return x
        if not self.normalize_obs:
            return x.astype(jnp.float32)
        std = jnp.maximum(jnp.sqrt(norm.var), _NORM_STD_MIN)
        return jnp.clip((x.astype(jnp.float32) - norm.mean) / std, -_NORM_CLIP, _NORM_CLIP)

    def observe(self, state: AgentState, obs, hparams: dict) -> AgentState:
        """Merge collected observations (..., obs_size) into the normaliser when
        ``hparams["norm_from_rollouts"]`` is on (> 0.5); else, or with ``normalize_obs=False``
        (always for images), ``state`` unchanged (see the module doc)."""
        if not self.normalize_obs:
            return state
        return state.replace(norm=self._merge_where(
            hparams["norm_from_rollouts"] > 0.5, state.norm,
            jnp.reshape(obs, (-1, self.obs_size))))

    def _merge_where(self, flag, norm: NormState, x) -> NormState:
        """``norm`` merged with the rows of x where the traced bool ``flag`` holds, else
        ``norm``."""
        new = self._update_norm(norm, x)
        return jax.tree.map(lambda a, b: jnp.where(flag, a, b), new, norm)

    def _update_norm(self, norm: NormState, x) -> NormState:
        """Chan et al.'s parallel mean/variance update with the rows of x (B, obs_size)."""
        x = x.astype(jnp.float32)
        n_b = jnp.float32(x.shape[0])
        mean_b, var_b = jnp.mean(x, 0), jnp.var(x, 0)
        total = norm.count + n_b
        delta = mean_b - norm.mean
        mean = norm.mean + delta * n_b / total
        m2 = norm.var * norm.count + var_b * n_b + jnp.square(delta) * norm.count * n_b / total
        return NormState(count=total, mean=mean, var=m2 / total)

    def _unit(self, action):
        return normalise_action(action, jnp.asarray(self.action_low), jnp.asarray(self.action_high))

    def policy_unit(self, actor_params, o, g):
        """Deterministic policy in unit actions (TD3: pi(o, g); SAC: tanh of the Gaussian mean).

        o and g are already normalised.
        """
        if self.kind == "td3":
            return self._unit(self.actor.apply(actor_params, o, g))
        return TanhGaussianActor.mode(self.actor.apply(actor_params, o, g))

    def _smoothed_target_action(self, actor_params, o, g, key, hparams):
        """TD3 target-policy smoothing, or SAC's deterministic target action (graph critic)."""
        a = self.policy_unit(actor_params, o, g)
        return a if self.kind == "sac" else self._smooth(a, key, hparams)

    @staticmethod
    def _smooth(a, key, hparams):
        """TD3's clipped Gaussian noise N(0, policy_noise^2) on unit actions a."""
        noise = hparams["policy_noise"] * jax.random.normal(key, a.shape)
        noise = jnp.clip(noise, -hparams["noise_clip"], hparams["noise_clip"])
        return jnp.clip(a + noise, -1.0, 1.0)

    # ---- public API --------------------------------------------------------------------------
    def init(self, key: jax.Array) -> AgentState:
        """Fresh parameters (targets are copies), Adam states, alpha = init_alpha, step 0."""
        k_actor, k_critic, k_graph = jax.random.split(key, 3)
        a = jnp.zeros((1, self.action_size), jnp.float32)
        if self.is_image:
            o = jnp.zeros((1,) + self.image_shape, jnp.uint8)
            f = jnp.zeros((1, self.features), jnp.float32)
        else:
            o = f = jnp.zeros((1, self.obs_size), jnp.float32)
        actor_params = self.actor.init(k_actor, f, f)
        critic_params = self.critic.init(k_critic, o, o, a)
        graph_params = self.critic.init(k_graph, o, o, a)
        norm_size = 1 if self.is_image else self.obs_size  # images: no normaliser (unused)
        log_alpha = jnp.log(jnp.float32(self.init_alpha))
        return AgentState(
            actor_params=actor_params, critic_params=critic_params,
            target_actor_params=actor_params, target_critic_params=critic_params,
            graph_params=graph_params, target_graph_params=graph_params,
            actor_opt_state=_ADAM.init(actor_params), critic_opt_state=_ADAM.init(critic_params),
            graph_opt_state=_ADAM.init(graph_params), log_alpha=log_alpha,
            alpha_opt_state=_ADAM.init(log_alpha),
            norm=NormState(count=jnp.float32(0.0), mean=jnp.zeros(norm_size, jnp.float32),
                           var=jnp.ones(norm_size, jnp.float32)),
            step=jnp.zeros((), jnp.int32))

    def act(self, state: AgentState, obs, goal, key, hparams: dict, explore: bool):
        """Actions in [low, high] for obs/goal of shape (..., obs_size); `explore` is static.

        TD3 explore: pi + N(0, (expl_noise * a_max)^2), clipped, and with probability
        random_eps a uniform-random action instead. SAC explore: a sample of pi. Not exploring:
        the deterministic policy (TD3 pi, SAC tanh(mean)).
        """
        check_agent_hparams(self.kind, hparams)
        o, g = self.normalise_obs(state.norm, obs), self.normalise_obs(state.norm, goal)
        o, g = self._actor_in(state.critic_params, o, g)
        if not explore:
            a = self.policy_unit(state.actor_params, o, g)
        elif self.kind == "sac":
            a = self.actor.apply(state.actor_params, o, g).sample(seed=key)
        else:
            k_noise, k_rand, k_mask = jax.random.split(key, 3)
            a = self.policy_unit(state.actor_params, o, g)
            a = jnp.clip(a + hparams["expl_noise"] * jax.random.normal(k_noise, a.shape), -1, 1)
            rand = jax.random.uniform(k_rand, a.shape, minval=-1.0, maxval=1.0)
            use_rand = jax.random.uniform(k_mask, a.shape[:-1] + (1,)) < hparams["random_eps"]
            a = jnp.where(use_rand, rand, a)
        return unnormalise_action(a, jnp.asarray(self.action_low), jnp.asarray(self.action_high))

    def critic_target(self, state: AgentState, next_o, g, reward, key, hparams):
        """TD target y (B,) for the agent's critic, inputs normalised, clipped to [q_min, 0]."""
        ft_o, ft_g = self.encode_pair(state.target_critic_params, next_o, g)
        if self.kind == "td3":
            a_next = self._smoothed_target_action(state.target_actor_params, ft_o, ft_g, key,
                                                  hparams)
            bonus = 0.0
        else:
            a_next, logp = self.actor.apply(
                state.actor_params, *self._actor_in(state.critic_params, next_o, g)
            ).sample_and_log_prob(seed=key)
            bonus = -jnp.exp(state.log_alpha) * logp
        q_next = jnp.min(self._q(state.target_critic_params, ft_o, ft_g, a_next), 0)
        return self._reach_y(reward, q_next + bonus, hparams["agent_reach_terminal"])

    def graph_target(self, state: AgentState, next_o, g, reward, key, hparams):
        """TD target (B,) for the graph critic: the target actor's action, no entropy term."""
        tc, tg = state.target_critic_params, state.target_graph_params
        # the target actor reads the target agent critic's features; Q the target graph critic's
        a_next = self._smoothed_target_action(state.target_actor_params,
                                              *self.encode_pair(tc, next_o, g), key, hparams)
        q_next = jnp.min(self._q(tg, *self.encode_pair(tg, next_o, g), a_next), 0)
        return self._reach_y(reward, q_next, hparams["graph_reach_terminal"])

    def _reach_y(self, reward, v_next, terminal):
        """A TD target from the reward and the next state's value, clipped to [q_min, 0].
        ``terminal`` on (a traced 0/1: ``graph_reach_terminal`` for the graph critic,
        ``agent_reach_terminal`` for the agent's): a transition that reaches its goal (reward 0)
        ends there, y = 0, so Q counts the steps to the goal's first reach (Eq. 3's derivation,
        ``temporal_distance``'s convention); off (the paper's reward): y = r + gamma V' always,
        and Q also counts the steps spent outside the radius after the reach, i.e. how well the
        policy stays on the goal. Rewards are 0 (reached) or -1."""
        stop = (terminal > 0.5) & (reward > -0.5)
        return jnp.clip(reward + self.gamma * jnp.where(stop, 0.0, v_next), self.q_min, 0.0)

    def actor_loss(self, actor_params, critic_params, log_alpha, o, g, key, hparams):
        """(L_pi, log pi (B,) or zeros) per the module docstring; inputs normalised."""
        o, g = self._actor_in(critic_params, o, g)
        if self.kind == "td3":
            a = self._unit(self.actor.apply(actor_params, o, g))
            q1 = self._q1(critic_params, o, g, a)
            loss = -jnp.mean(q1) + hparams["action_l2"] * jnp.mean(jnp.square(a))
            return loss, jnp.zeros(o.shape[:-1])
        a, logp = self.actor.apply(actor_params, o, g).sample_and_log_prob(seed=key)
        q = jnp.min(self._q(critic_params, o, g, a), 0)
        return jnp.mean(jax.lax.stop_gradient(jnp.exp(log_alpha)) * logp - q), logp

    def _fused_targets(self, state: AgentState, o2, g, r, go2, gg, gr, k_critic, k_graph,
                       hparams):
        """`critic_target` and `graph_target` (vectors) with the two target twin critics
        evaluated as one vmap over their stacked parameters (TD3: one target-actor pass over
        both batches). Same values as the two separate calls."""
        b = o2.shape[0]
        if self.kind == "td3":
            a_both = self.policy_unit(state.target_actor_params, jnp.concatenate([o2, go2]),
                                      jnp.concatenate([g, gg]))
            a_c = self._smooth(a_both[:b], k_critic, hparams)
            a_g = self._smooth(a_both[b:], k_graph, hparams)
            bonus = 0.0
        else:
            a_c, logp = self.actor.apply(state.actor_params, o2, g).sample_and_log_prob(
                seed=k_critic)
            bonus = -jnp.exp(state.log_alpha) * logp
            a_g = self._smoothed_target_action(state.target_actor_params, go2, gg, k_graph,
                                               hparams)
        targets = _stack(state.target_critic_params, state.target_graph_params)
        q = jax.vmap(lambda p, o_, g_, a_: jnp.min(self._q(p, o_, g_, a_), 0))(
            targets, jnp.stack([o2, go2]), jnp.stack([g, gg]), jnp.stack([a_c, a_g]))
        y = self._reach_y(r, q[0] + bonus, hparams["agent_reach_terminal"])
        gy = self._reach_y(gr, q[1], hparams["graph_reach_terminal"])
        return y, gy

    def _critic_step(self, params, opt_state, o, g, a, y, lr):
        """One Adam step of a twin critic on the TD loss sum_i mean_B (Q_i(o, g, a) - y)^2."""
        def loss(p):
            q = self._q(p, *self.encode_pair(p, o, g), a)
            return _twin_mse(q, y), q

        (value, q), grads = jax.value_and_grad(loss, has_aux=True)(params)
        params, opt_state = _adam_step(params, grads, opt_state, lr)
        return params, opt_state, value, q

    def update(self, state: AgentState, batch, graph_batch, key, hparams: dict,
               schedule_step: jax.Array | None = None, static_actor: bool | None = None):
        """One gradient step of critic, graph critic, and (on schedule) actor, alpha, targets.

        batch / graph_batch: `buffer.Batch` with obs, action, next_obs, goal (B, .), reward (B,).
        schedule_step: the update count the actor and target schedules read (default
        ``state.step``). Under ``vmap`` over seeds ``state.step`` is batched, which turns the
        ``lax.cond`` into a select that runs the actor every step; an unbatched count equal to
        it (all members make the same number of updates) keeps both real branches.
        static_actor: a Python bool fixes the actor step at trace time (no ``lax.cond``: the
        caller unrolls the schedule, see ``Baseline.update_steps``); then the Polyak update is
        a select on the traced schedule (a few fused element-wise kernels), also no cond.
        Returns (new AgentState, metrics dict of float32 scalars, the same keys for both kinds).
        """
        check_agent_hparams(self.kind, hparams)
        obs_rank = 1 + (len(self.image_shape) if self.is_image else 1)
        chex.assert_rank([batch.obs, batch.reward], [obs_rank, 1])
        k_critic, k_actor, k_graph = jax.random.split(key, 3)
        if self.is_image and self.image_shift > 0:
            # folded, not split, so the other keys (and so the TD3 / SAC noise) stay as without
            ks = jax.random.split(jax.random.fold_in(key, 0x5EED), 6)
            shift = lambda k, x: random_shift(k, x, self.image_shift)
            batch = batch.replace(obs=shift(ks[0], batch.obs),
                                  next_obs=shift(ks[1], batch.next_obs),
                                  goal=shift(ks[2], batch.goal))
            graph_batch = graph_batch.replace(obs=shift(ks[3], graph_batch.obs),
                                              next_obs=shift(ks[4], graph_batch.next_obs),
                                              goal=shift(ks[5], graph_batch.goal))
        norm = lambda x: self.normalise_obs(state.norm, x)
        o, g, o2 = norm(batch.obs), norm(batch.goal), norm(batch.next_obs)

        go, gg, go2 = norm(graph_batch.obs), norm(graph_batch.goal), norm(graph_batch.next_obs)
        a, ga = self._unit(batch.action), self._unit(graph_batch.action)
        fused = self.fuse_critics and not self.is_image
        if fused:  # both twin critics' TD steps as one vmap over the stacked pair
            y, gy = self._fused_targets(state, o2, g, batch.reward, go2, gg, graph_batch.reward,
                                        k_critic, k_graph, hparams)
            p2, opt2, loss2, q2 = jax.vmap(self._critic_step, in_axes=(0,) * 6 + (None,))(
                _stack(state.critic_params, state.graph_params),
                _stack(state.critic_opt_state, state.graph_opt_state), jnp.stack([o, go]),
                jnp.stack([g, gg]), jnp.stack([a, ga]), jnp.stack([y, gy]), hparams["critic_lr"])
            (critic_params, graph_params), (critic_opt, graph_opt) = _unstack(p2), _unstack(opt2)
            c_loss, g_loss, q, gq = loss2[0], loss2[1], q2[0], q2[1]
        else:
            y = self.critic_target(state, o2, g, batch.reward, k_critic, hparams)
            critic_params, critic_opt, c_loss, q = self._critic_step(
                state.critic_params, state.critic_opt_state, o, g, a, y, hparams["critic_lr"])

        # Actor and temperature, every actor_every steps (on the fresh critic, as TD3 does).
        def actor_step(_):
            (a_loss, logp), grads = jax.value_and_grad(self.actor_loss, has_aux=True)(
                state.actor_params, critic_params, state.log_alpha, o, g, k_actor, hparams)
            actor_params, actor_opt = _adam_step(state.actor_params, grads,
                                                 state.actor_opt_state, hparams["actor_lr"])
            log_alpha, alpha_opt, al_loss = state.log_alpha, state.alpha_opt_state, 0.0
            if self.kind == "sac":
                target = hparams["target_entropy"] * self.action_size
                err = jax.lax.stop_gradient(logp + target)  # log pi + target_entropy
                alpha_loss = lambda la: -jnp.mean(la * err)
                al_loss, grad = jax.value_and_grad(alpha_loss)(state.log_alpha)
                log_alpha, alpha_opt = _adam_step(state.log_alpha, grad, state.alpha_opt_state,
                                                  hparams["alpha_lr"])
            return (actor_params, actor_opt, log_alpha, alpha_opt,
                    jnp.float32(a_loss), jnp.float32(al_loss), -jnp.mean(logp))

        def skip_actor(_):
            return (state.actor_params, state.actor_opt_state, state.log_alpha,
                    state.alpha_opt_state, jnp.float32(0), jnp.float32(0), jnp.float32(0))

        sched = state.step if schedule_step is None else jnp.asarray(schedule_step, jnp.int32)
        if static_actor is None:
            do_actor = sched % self.actor_every == 0
            actor_out = jax.lax.cond(do_actor, actor_step, skip_actor, None)
        else:
            do_actor = jnp.asarray(bool(static_actor))
            actor_out = actor_step(None) if static_actor else skip_actor(None)
        actor_params, actor_opt, log_alpha, alpha_opt, a_loss, al_loss, entropy = actor_out

        # Graph critic on its own (fully relabelled) batch (done above when fused).
        if not fused:
            gy = self.graph_target(state, go2, gg, graph_batch.reward, k_graph, hparams)
            graph_params, graph_opt, g_loss, gq = self._critic_step(
                state.graph_params, state.graph_opt_state, go, gg, ga, gy, hparams["critic_lr"])

        # Polyak targets on schedule.
        do_target = sched % self.target_every == 0
        tau = hparams["tau"]
        online = (actor_params, critic_params, graph_params)
        targets = (state.target_actor_params, state.target_critic_params,
                   state.target_graph_params)
        polyak = lambda t: jax.tree.map(lambda x, p: (1.0 - tau) * x + tau * p, t, online)
        if static_actor is None:
            targets = jax.lax.cond(do_target, polyak, lambda t: t, targets)
        else:
            targets = jax.tree.map(lambda new, old: jnp.where(do_target, new, old),
                                   polyak(targets), targets)

        new_state = state.replace(
            actor_params=actor_params, critic_params=critic_params, graph_params=graph_params,
            target_actor_params=targets[0], target_critic_params=targets[1],
            target_graph_params=targets[2],
            actor_opt_state=actor_opt, critic_opt_state=critic_opt, graph_opt_state=graph_opt,
            log_alpha=log_alpha, alpha_opt_state=alpha_opt,
            # merged with the batch's obs unless norm_from_rollouts (then ``observe`` feeds it)
            norm=(self._merge_where(hparams["norm_from_rollouts"] <= 0.5, state.norm, batch.obs)
                  if self.normalize_obs else state.norm),
            step=state.step + 1)
        metrics = {
            "critic_loss": c_loss, "q_mean": jnp.mean(q), "target_mean": jnp.mean(y),
            "actor_loss": a_loss, "alpha_loss": al_loss, "entropy": entropy,
            # SAC's temperature ("alpha" in the trainer's metrics is Eq. 6's mixture ratio)
            "sac_alpha": jnp.exp(log_alpha) if self.kind == "sac" else jnp.float32(0),
            "actor_updated": do_actor.astype(jnp.float32),
            "graph_critic_loss": g_loss, "graph_q_mean": jnp.mean(gq),
            "graph_target_mean": jnp.mean(gy),
            # the batches' mean reward: -1 where no goal is reached, 0 where all are (HER
            # goals an agent that barely moves already reaches carry little signal)
            "reward_mean": jnp.mean(batch.reward),
            "graph_reward_mean": jnp.mean(graph_batch.reward),
        }
        return new_state, metrics

    def temporal_distance(self, state: AgentState, obs_i, obs_j):
        """TemporalDist(o_i -> o_j) (paper Eq. 3, Appendix A.3), broadcast over leading dims.

        `d = log_gamma(1 + (1 - gamma) Q)`, Q = min over the twin graph critics of
        Q^graph(o_i, pi(o_i, o_j), o_j) with the online actor's deterministic action: the
        minimum Q is the *larger* (pessimistic) distance. 1 + (1 - gamma) Q is floored at 1e-6
        (Q just above -1/(1-gamma)) so d is finite, at most log(1e-6)/log(gamma) (1375 steps
        at gamma 0.99), and d is clamped >= 0.

        Convention: rewards are reward(o_{t+1}, g), so a goal first reached on the n-th step
        earns n - 1 rewards of -1 and d reads n - 1 (the paper's derivation counts n); add 1
        where a step count is wanted (e.g. a waypoint time budget).
        """
        return self.distance_from_embeddings(state, self.embed(state, obs_i),
                                             self.embed(state, obs_j))

    def embed(self, state: AgentState, obs):
        """One vector per observation (..., embedding_size) that `distance_from_embeddings`
        reads: the normalised observation, or for images the agent critic's and the graph
        critic's features concatenated (each image goes through the two encoders once)."""
        x = self.normalise_obs(state.norm, obs)
        if not self.is_image:
            return x
        return jnp.concatenate([self.encode(state.critic_params, x),
                                self.encode(state.graph_params, x)], axis=-1)

    def distance_from_embeddings(self, state: AgentState, emb_i, emb_j):
        """TemporalDist between `embed` vectors (see `temporal_distance`), broadcast over
        leading dims."""
        lead = jnp.broadcast_shapes(emb_i.shape[:-1], emb_j.shape[:-1])
        e_i = jnp.broadcast_to(emb_i, lead + emb_i.shape[-1:])
        e_j = jnp.broadcast_to(emb_j, lead + emb_j.shape[-1:])
        if self.is_image:
            f = self.features
            (a_i, g_i), (a_j, g_j) = (e_i[..., :f], e_i[..., f:]), (e_j[..., :f], e_j[..., f:])
        else:
            (a_i, g_i), (a_j, g_j) = (e_i, e_i), (e_j, e_j)
        a = self.policy_unit(state.actor_params, a_i, a_j)
        q = jnp.min(self._q(state.graph_params, g_i, g_j, a), 0)
        arg = jnp.clip(1.0 + (1.0 - self.gamma) * q, _TD_ARG_MIN, 1.0)
        return jnp.maximum(jnp.log(arg) / math.log(self.gamma), 0.0)

    def pairwise_temporal_distance(self, state: AgentState, obs_a, obs_b):
        """All pairs: (N, obs), (M, obs) -> (N, M) with [n, m] = TemporalDist(a_n -> b_m).

        Each observation is embedded once (for images: N + M encoder passes, not N x M)."""
        return self.distance_from_embeddings(state, self.embed(state, obs_a)[:, None],
                                             self.embed(state, obs_b)[None])


def make_agent(kind: str, obs_size: int, action_size: int, action_low, action_high,
               hidden: Sequence[int] = (256, 256, 256), gamma: float = 0.99, actor_every: int = 2,
               target_every: int = 10, init_alpha: float = 1.0,
               normalize_obs: bool = True, image_shape: Sequence[int] | None = None,
               encoder_features: int = 50, encoder_filters: int = 32,
               encoder_strides: Sequence[int] = (2, 2, 2, 1),
               fuse_critics: bool | None = None, activation_dtype: str = "float32",
               conv_dtype: str = "float32", image_shift: int = 0,
               conv_impl: str = "auto") -> Agent:
    """Build a TD3 or SAC agent; actor and critics share `hidden` (paper: 3 x 256).

    ``image_shape`` (H, W, C): observations are uint8 images of that shape (``obs_size`` must be
    their product); the critics get `PixelEncoder`s (``encoder_*``), see the module docstring.
    ``fuse_critics``: for vectors the agent and graph critics' TD steps run as one vmap over
    the stacked pair (same updates, a third fewer matmuls), for images each (observation,
    goal) pair goes through an encoder in one call (`encode_pair`); False runs them one after
    the other; None (default) fuses unless the default JAX backend is the CPU (there the
    batched matmuls and the stacked convolutions were slower). ``activation_dtype``
    ("float32" or "bfloat16"): the computation dtype of the actor's and critics' hidden layers
    (``networks.MLP``); parameters, optimiser state, output layers, losses and TD targets stay
    float32. ``conv_dtype`` (the same names; images only): the computation dtype of the
    critic encoders' convolutions (``networks.PixelEncoder``). ``image_shift`` (images only;
    0 off): DrQ's random shift by up to that many pixels on every image an update reads.
    ``conv_impl`` (images only): "xla" (``nn.Conv``) or "matmul" (``networks.MatmulConv``,
    the same parameters; vmapped over members it is a batched matmul, not a grouped conv) or
    "auto" (default: "matmul" on a CPU backend, else "xla"; ``config.resolve_conv_impl``).

    Raises ValueError naming the field for an unknown kind or a bad size, bound or interval.
    """
    _check_kind(kind)
    for name, value in (("obs_size", obs_size), ("action_size", action_size),
                        ("actor_every", actor_every), ("target_every", target_every)):
        if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    hidden = tuple(hidden)
    if not hidden or any(not isinstance(h, int) or h <= 0 for h in hidden):
        raise ValueError(f"hidden must be a non-empty sequence of positive ints, got {hidden!r}")
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma!r}")
    if not init_alpha > 0.0:
        raise ValueError(f"init_alpha must be > 0, got {init_alpha!r}")
    low = np.asarray(action_low, np.float32).reshape(-1)
    high = np.asarray(action_high, np.float32).reshape(-1)
    if low.shape != (action_size,) or high.shape != (action_size,):
        raise ValueError(f"action_low/action_high must have shape ({action_size},), got "
                         f"{low.shape} and {high.shape}")
    if not np.all(low < high):
        raise ValueError(f"action_low must be < action_high, got {low} and {high}")
    if activation_dtype not in ACTIVATION_DTYPES:
        raise ValueError(f"activation_dtype must be one of {sorted(ACTIVATION_DTYPES)}, got "
                         f"{activation_dtype!r}")
    if conv_dtype not in ACTIVATION_DTYPES:
        raise ValueError(f"conv_dtype must be one of {sorted(ACTIVATION_DTYPES)}, got "
                         f"{conv_dtype!r}")
    dtype = jnp.dtype(activation_dtype)
    if kind == "td3":
        actor = DeterministicActor(hidden, tuple(low.tolist()), tuple(high.tolist()), dtype)
    else:
        actor = TanhGaussianActor(hidden, action_size, dtype)
    critic, features = TwinCritic(hidden, dtype), 0
    if image_shape is not None:
        image_shape = tuple(int(s) for s in image_shape)
        if len(image_shape) != 3 or int(np.prod(image_shape)) != obs_size:
            raise ValueError(f"image_shape must be (H, W, C) with H*W*C = obs_size={obs_size}, "
                             f"got {image_shape}")
        strides = tuple(encoder_strides)
        for name, value in (("encoder_features", encoder_features),
                            ("encoder_filters", encoder_filters)):
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if not strides or any(not isinstance(v, int) or v <= 0 for v in strides):
            raise ValueError(f"encoder_strides must be positive ints, got {strides!r}")
        if (not isinstance(image_shift, int) or isinstance(image_shift, bool) or image_shift < 0
                or 2 * image_shift >= min(image_shape[:2])):
            raise ValueError(f"image_shift must be an int in [0, {min(image_shape[:2]) // 2}), "
                             f"got {image_shift!r}")
        if conv_impl not in CONV_IMPLS:
            raise ValueError(f"conv_impl must be one of {CONV_IMPLS}, got {conv_impl!r}")
        critic = EncodedTwinCritic(hidden, encoder_features, encoder_filters, strides, dtype,
                                   jnp.dtype(conv_dtype), resolve_conv_impl(conv_impl))
        features, normalize_obs = encoder_features, False
    return Agent(kind=kind, obs_size=obs_size, action_size=action_size, action_low=low,
                 action_high=high, hidden=hidden, gamma=float(gamma), actor_every=actor_every,
                 target_every=target_every, init_alpha=float(init_alpha),
                 normalize_obs=normalize_obs, actor=actor, critic=critic,
                 image_shape=image_shape, features=features,
                 fuse_critics=(jax.default_backend() != "cpu") if fuse_critics is None
                 else bool(fuse_critics), image_shift=image_shift if image_shape else 0)
