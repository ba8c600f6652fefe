"""The CQM trainer as pure functions: ``make_train(config, env) -> Trainer``.

One CQM iteration (paper Algorithm 1, SPEC section 2) for the E parallel envs of one member
(a seed, or one point of a sweep):
  1. reset; curriculum goal (Eq. 5) from the landmark graph, its counts N(l_i) from the VQ
     buffer's observations (``recent_counts``, ours, on by default; off: the visits since the
     last rebuild), or with probability alpha the final goal; x-y noise on curriculum goals
     (``goal_noise``);
  2. plan waypoints on the graph from psi(phi(o_0)) (``start_landmark``; images: o_0) to the
     goal (``graph.plan_path``);
  3. roll out H steps following waypoints (``waypoints.advance_waypoint``), acting with
     exploration; the first ``random_episodes`` episodes act at random. In the same rollout
     (one ``lax.scan`` over 2 E envs, training envs first) run E evaluation episodes on the
     final goal(s) with the deterministic policy and planning, which give the success metrics
     (not stored, not counted as env steps);
  4. store the training episodes in the RL buffer and the (smaller, recent) VQ buffer; count
     visited codes;
  5. every M iterations (``graph_every``, 1 by default: an iteration is E episodes, the
     paper's M = 5 is episodes of one env), from the end of the random phase but not before
     iteration 1: refit alpha (Eq. 6, KDE KL), resample dead codes, rebuild the graph
     (Alg. 2 + edges + Floyd-Warshall), reset the visit counts;
  6. gradient steps: agent critic/actor + graph critic (``Baseline.update_steps``) and VQ-VAE.
     Before the first iteration's VQ steps, with ``vq_data_init`` on (ours, on by default), the
     codebook is set to encoder outputs of that iteration's data (``_vq_data_init``); after
     them, with ``early_resample`` on (ours, on by default), the codes those VQ steps left
     unused are re-drawn from data (``_early_resample``).

Because the evaluation episodes share step 3's rollout, they measure the agent and graph as
they are at the start of the iteration, i.e. after the previous iteration's steps 5-6: the
success metrics of iteration t are those of the agent trained for t - 1 iterations (the first
iteration's, of the untrained agent). Runs before 2026-12-13 (the README's PointNMaze results
among them) evaluated in a separate rollout after step 6, so they reported the same measurement
one iteration earlier. A rollout step is latency-bound on a GPU (2.8 ms for 32 PointNMaze envs
on an H200, ``benchmarks/results/component_speed_h200.md``), so one rollout of 2 E envs should
cost about as much as one of E, halving the rollout time (not yet measured on a GPU).

The loop grows from the plain HER baseline (``cqm_jax.baseline``): its rollout and update
steps are reused, and ``curriculum=0`` is exactly that baseline's final-goal training.

The paper's ablation switches (``curriculum``, ``use_graph``, ``planning``,
``goal_convergence``; Fig. 9) are traced 0/1 hyperparameters like the learning rates: both
paths are computed and ``jnp.where`` keeps one, so the full method and each ablation can be
members of one compiled program (``train.py --ablations``).

Image envs (-Viz; see docs/VISION.md): the agent's critics encode images (``agents``), the RL
buffer keeps each image with its state (``buffer.ImageBuffer``) and its recent end is the VQ
buffer, the VQ-VAE is the conv one (latent 32), and the landmarks are stored real observations:
per code, an observation quantised to it (image and state), refreshed at every rebuild
(``LandmarkState``; paper App. D "Vision-based Goal-Reaching Tasks"). Curriculum goals are those
images (no noise); the success test, waypoint test and the curriculum-distance metric read their
states. Graph distances go through ``agent.embed`` so that each image is encoded once per graph.
The KDE of Eq. 6 runs on VQ latents z_e: final-goal examples rendered by the env and recent
observations, both encoded.

Members are vmapped; the iteration counter is shared by all members and kept outside the
vmapped axis (``RunState.iteration``), so that "every M iterations" and "random phase" are
real branches of the compiled program rather than selects evaluated for every member.
"""

from __future__ import annotations

import contextlib
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from cqm_jax import config as config_lib
from cqm_jax import curriculum as curr_lib
from cqm_jax import graph as graph_lib
from cqm_jax import sharding
from cqm_jax import waypoints as wp_lib
from cqm_jax.agents import AgentState, make_agent
from cqm_jax.baseline import is_image_env, make_baseline
from cqm_jax.buffer import BufferState, make_buffer, make_image_buffer
from cqm_jax.config import MATMUL_PRECISIONS, TRACED, Config, derived, validate
from cqm_jax.vqvae import VQState, make_vqvae


@struct.dataclass
class VQBufferState:
    obs: jax.Array  # (n_vq_episodes, H + 1, obs_size) recent observations for the VQ-VAE
    insert_pos: jax.Array  # () int32
    size: jax.Array  # () int32 filled episode slots


@struct.dataclass
class LandmarkState:
    """Image envs: one stored real observation per VQ code (the landmark of that code)."""

    image: jax.Array  # (K, *image_shape) uint8
    state: jax.Array  # (K, state_size) float32 the state the image shows
    filled: jax.Array  # (K,) bool, the code has a landmark that quantises to it


@struct.dataclass
class ImageExtras:
    landmarks: LandmarkState
    last_goal_images: jax.Array  # (E, *image_shape) uint8 goals of the last iteration (plots)


@struct.dataclass
class MemberState:
    """Everything one member (seed / sweep point) learns; vmapped over members."""

    key: jax.Array
    agent: AgentState
    buffer: BufferState
    vq: VQState
    vq_buffer: VQBufferState | None  # None for image envs (the RL buffer's recent end)
    graph: graph_lib.GraphState
    curriculum: curr_lib.CurriculumState
    alpha: jax.Array  # () mixture weight of Eq. 6
    kl: jax.Array  # () last KL(p_gf || p_ag)
    last_goals: jax.Array  # (E, obs_size) goals handed out in the last iteration (for plots);
    # image envs: their states (E, state_size)
    last_is_final: jax.Array  # (E,) bool, whether each was the final goal


@struct.dataclass
class ImageMemberState(MemberState):
    """A member of an image-env run: ``MemberState`` plus the landmark store (a subclass, so
    state-env states and their checkpoints have no extra node)."""

    images: ImageExtras


@struct.dataclass
class RunState:
    """The whole training state: members (leading axis) plus the shared counters."""

    members: MemberState
    iteration: jax.Array  # () int32, iterations done (shared by all members)
    env_steps: jax.Array  # () int32, env steps collected per member


def noisy_state_goals(env, goals, noise_xy, free_space):
    """SPEC step 1's curriculum-goal noise for state envs: ``goals`` (..., obs) moved by
    ``noise_xy`` (..., 2). With ``free_space`` on (traced 0/1, ``goal_noise_free_space``) a goal
    whose moved x-y lies in a wall (``env.in_free_space`` false) stays where it was, as image
    envs keep such a landmark; envs without ``in_free_space`` (the ant) always move it."""
    moved = env.goal_noise_xy(goals, noise_xy)
    if not hasattr(env, "in_free_space"):
        return moved
    keep = graph_lib.switch_on(free_space) & ~env.in_free_space(env.xy(moved))
    return jnp.where(keep[..., None], goals, moved)


def hparams_from_config(cfg: Config) -> dict:
    """The traced scalars of a config as float32 (names as the agent expects them)."""
    hp = {name: jnp.float32(getattr(cfg, name)) for name in TRACED}
    hp["init_alpha"] = hp.pop("sac_init_alpha")
    hp["alpha_lr"] = hp.pop("sac_alpha_lr")
    hp["target_entropy"] = hp.pop("sac_target_entropy")
    return hp


@dataclasses.dataclass(frozen=True, eq=False)
class Trainer:
    """Static pieces bound by :func:`make_train`; ``init`` and ``train_chunk`` are pure."""

    cfg: Config
    env: Any
    agent: Any
    buffer: Any
    vq: Any
    baseline: Any
    sizes: dict
    n_members: int
    image: bool = False  # image observations (-Viz envs)

    # ------------------------------------------------------------------ init
    def init_member(self, key: jax.Array) -> MemberState:
        cfg, env = self.cfg, self.env
        k_agent, k_vq, k_run = jax.random.split(key, 3)
        obs_size = env.observation_size
        n_vq = self.sizes["vq_buffer_episodes"]
        if self.image:
            shape, k, n = tuple(env.observation_shape), cfg.num_codes, cfg.num_envs
            lm = LandmarkState(image=jnp.zeros((k,) + shape, jnp.uint8),
                               state=jnp.zeros((k, env.state_size), jnp.float32),
                               filled=jnp.zeros((k,), bool))
            return ImageMemberState(
                key=k_run, agent=self.agent.init(k_agent), buffer=self.buffer.init(),
                vq=self.vq.init(k_vq), vq_buffer=None,
                graph=graph_lib.empty_graph(self.max_nodes, shape, jnp.uint8),
                curriculum=curr_lib.init_curriculum(k),
                alpha=jnp.float32(0.0), kl=jnp.float32(jnp.inf),
                last_goals=jnp.zeros((n, env.state_size), jnp.float32),
                last_is_final=jnp.ones((n,), bool),
                images=ImageExtras(landmarks=lm,
                                        last_goal_images=jnp.zeros((n,) + shape, jnp.uint8)))
        return MemberState(
            key=k_run, agent=self.agent.init(k_agent), buffer=self.buffer.init(),
            vq=self.vq.init(k_vq),
            vq_buffer=VQBufferState(obs=jnp.zeros((n_vq, env.horizon + 1, obs_size), jnp.float32),
                                    insert_pos=jnp.int32(0), size=jnp.int32(0)),
            graph=graph_lib.empty_graph(self.max_nodes, obs_size),
            curriculum=curr_lib.init_curriculum(cfg.num_codes),
            alpha=jnp.float32(0.0), kl=jnp.float32(jnp.inf),
            last_goals=jnp.zeros((cfg.num_envs, obs_size), jnp.float32),
            last_is_final=jnp.ones((cfg.num_envs,), bool))

    def precision(self):
        """Context for tracing the trainer's functions: every matmul and conv inside it uses
        ``cfg.matmul_precision``'s dot algorithm (``config.MATMUL_PRECISIONS``); "default"
        leaves JAX's choice. ``init`` and ``train_chunk`` enter it themselves; a caller that
        jits other methods (benchmarks) wraps them in it."""
        algo = MATMUL_PRECISIONS[self.cfg.matmul_precision]
        return contextlib.nullcontext() if algo is None else jax.default_matmul_precision(algo)

    def init(self, key: jax.Array, hparams: dict | None = None) -> RunState:
        """Members from one root key: member i gets ``fold_in(key, i mod cfg.seeds)``.

        ``hparams`` (the stacked member hyperparameters, optional): SAC members then start at
        their own temperature ``hparams["init_alpha"]`` (a ``sac_init_alpha`` sweep); without
        it every member starts at ``cfg.sac_init_alpha``. Nothing else of the state reads them.

        Members are ordered point-major (``train.members_of``: every seed of the first sweep
        point or ablation group, then of the next), so ``seed s`` of every point starts from the
        same networks, codebook and PRNG stream: sweeps and ablations compare paired seeds, and
        they part only where their hyperparameters act. Without sweeps, member i is seed i.
        """
        seed = jnp.arange(self.n_members) % max(self.cfg.seeds, 1)
        keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(seed)
        with self.precision():
            members = jax.vmap(self.init_member)(keys)
        if hparams is not None and self.agent.kind == "sac":
            log_alpha = jnp.log(jnp.broadcast_to(jnp.asarray(hparams["init_alpha"], jnp.float32),
                                                 members.agent.log_alpha.shape))
            members = members.replace(agent=members.agent.replace(log_alpha=log_alpha))
        return RunState(members=members, iteration=jnp.int32(0), env_steps=jnp.int32(0))

    @property
    def max_nodes(self) -> int:
        cfg = self.cfg
        return min(cfg.max_nodes, cfg.num_codes) if cfg.landmarks == "codes" else cfg.max_nodes

    # ------------------------------------------------------------------ pieces
    def _dist_fn(self, agent_state):
        return lambda a, b: self.agent.temporal_distance(agent_state, a, b)

    def graph_start(self, m: MemberState, hp, obs0):
        """Where o_0 enters the graph (state envs; any leading dims): with ``start_landmark``
        on (traced 0/1, default 1) its own landmark psi(phi(o_0)), the paper's "add phi(o_0)
        to the graph" (Sec. 4.3); off, o_0 itself (ours until session 7).

        Why the landmark: every graph-critic pair it trained on shares one episode's spin and
        the landmarks carry the codes' mean one, while o_0 has its reset spin, a pair the critic
        never saw. On an H200 (session 7, PointSpiralMaze at 440k) TemporalDist(o_0 -> the first
        cell of the shortest path, 4 steps) read 23-71 and from psi(phi(o_0)) 6-17
        (``benchmarks/inspect_run.py`` probes), and no member had a plan to the final goal.
        With ``stored_landmarks`` on, o_0 itself: the landmarks are then real observations
        like o_0, and psi(phi(o_0)) would carry its code's mean position, not the start's.
        """
        start = self.vq.reconstruct(m.vq, obs0).astype(obs0.dtype)
        on = (graph_lib.switch_on(hp["start_landmark"])
              & ~graph_lib.switch_on(hp["stored_landmarks"]))
        return jnp.where(on, start, obs0)

    # images: a key of its own for the sampled histogram. fold_in(k, i) equals split(k, U)[i]
    # in this JAX, and the goal keys split k at most 3 ways, so index 0x5EED repeats none of
    # them (and the goal streams stay as they were before the switch)
    _COUNTS_STREAM = 0x5EED
    RECENT_COUNT_SAMPLES = 1024  # image envs (the conv encoder); state envs count every row

    def _visit_counts(self, m: MemberState, key, hp) -> curr_lib.CurriculumState:
        """Eq. 5's N(l_i). With ``recent_counts`` on: the codes, under the current codebook, of
        every observation in the VQ buffer (the recent episodes; image envs: 1,024 of them
        drawn from its episodes). Off: the visits since the last rebuild (``m.curriculum``),
        which restart at 0 at every rebuild, so with ``graph_every`` 1 they are 0 at every goal
        choice and Eq. 5 picks uniformly among the top-k."""
        if self.image:
            recent, _ = self._recent(m, jax.random.fold_in(key, self._COUNTS_STREAM),
                                     min(self.RECENT_COUNT_SAMPLES, self.cfg.kde_samples))
            codes, mask = self._quantize(m.vq, recent), None
        else:
            vb = m.vq_buffer
            codes = self.vq.quantize(m.vq, vb.obs.reshape(-1, vb.obs.shape[-1]))[0]
            filled = jnp.arange(vb.obs.shape[0]) < vb.size
            mask = jnp.broadcast_to(filled[:, None], vb.obs.shape[:2])
        hist = curr_lib.update_counts(curr_lib.init_curriculum(self.cfg.num_codes), codes,
                                      mask).counts
        return m.curriculum.replace(counts=jnp.where(
            graph_lib.switch_on(hp["recent_counts"]), hist, m.curriculum.counts))

    def _choose_goals(self, m: MemberState, key, hp, obs0, final_goal, random_phase):
        """Step 1: curriculum goal (Eq. 5), final goal with probability alpha (Eq. 6); the
        final goal for every env without curriculum (``hp["curriculum"]`` 0). The geodesics
        start at ``graph_start(o_0)``."""
        cfg, env = self.cfg, self.env
        n = cfg.num_envs
        k_pick, k_noise, k_mix = jax.random.split(key, 3)
        dist_fn = self._dist_fn(m.agent)
        g = m.graph
        d_start = jax.vmap(lambda o: graph_lib.geodesic_from_start(g, o, dist_fn,
                                                                   hp["use_graph"],
                                                                   hp["graph_hop_cost"]))(
            self.graph_start(m, hp, obs0))
        eta = curr_lib.node_uncertainty(self._visit_counts(m, key, hp), g.node_code, hp["eta_eps"])
        pick = lambda k, d: curr_lib.sample_curriculum_goal(k, g.nodes, g.node_mask, d, eta, cfg.top_k,
                                                            hp["reachable_only"])
        goal_c, idx = jax.vmap(pick)(jax.random.split(k_pick, n), d_start)
        noise = jax.random.uniform(k_noise, (n, 2), minval=-1.0, maxval=1.0) * hp["goal_noise"]
        goal_c = noisy_state_goals(env, goal_c, noise, hp["goal_noise_free_space"])
        use_final = ((jax.random.uniform(k_mix, (n,)) < m.alpha) | (idx < 0) | random_phase
                     | ~graph_lib.switch_on(hp["curriculum"]))
        return jnp.where(use_final[:, None], final_goal, goal_c), use_final

    def _plan(self, m: MemberState, hp, obs0, goals):
        """Step 2 for state envs: plans from ``graph_start(o_0)`` to each goal."""
        cfg = self.cfg
        dist_fn = self._dist_fn(m.agent)
        return jax.vmap(lambda o, g: graph_lib.plan_path(
            m.graph, o, g, dist_fn, cfg.max_waypoints, hp["planning"], hp["graph_hop_cost"]))(
            self.graph_start(m, hp, obs0), goals)

    def _reset(self, key, n: int | None = None):
        """``n`` (default ``num_envs``) reset envs with final goals drawn by the env."""
        return jax.vmap(self.env.reset)(jax.random.split(key, n or self.cfg.num_envs))

    def waypoint_reached(self, obs, waypoint, hp):
        """SPEC step 3: a waypoint is reached when the x-y parts lie within
        ``hp["waypoint_radius"]`` (0.5), whatever the env's success radius (1.0 for the ant
        mazes); batched. Image envs pass the states."""
        d = jnp.linalg.norm(self.env.xy(obs) - self.env.xy(waypoint), axis=-1)
        return d <= hp["waypoint_radius"]

    def _rollout(self, m: MemberState, key, hp, state0, random_phase, explore):
        """Steps 2-3: plan from each env's o_0 to its goal (``state0.goal``), follow waypoints.

        Any batch of envs (the iteration hands in training and evaluation envs together);
        ``random_phase`` and ``explore`` as ``Baseline.rollout``'s ``random_actions`` and
        ``explore`` (one for all envs, or one per env)."""
        env, n = self.env, state0.obs.shape[0]
        if self.image:
            plan, wp_states = self._plan_image(m, hp, state0.obs, state0.goal,
                                               state0.goal_state)
        else:
            plan = self._plan(m, hp, state0.obs, state0.goal)
        # TemporalDist counts a goal first reached on step n as n - 1 (rewards are r(o_{t+1}, g)),
        # so a waypoint's step budget is its distance + 1.
        plan = plan.replace(budgets=plan.budgets + 1.0)
        advance = jax.vmap(wp_lib.advance_waypoint, (0, 0, 0, None))

        reached = lambda o, w: self.waypoint_reached(o, w, hp)

        def goal_fn(wp, obs, _task_goal, _t):
            if not self.image:
                return advance(wp, obs, plan, reached)
            # images: the waypoint test reads the states, the policy the waypoint images
            wp, _ = advance(wp, obs, plan.replace(waypoints=wp_states), reached)
            rows = jnp.arange(n)
            return wp, (plan.waypoints[rows, wp.index], wp_states[rows, wp.index])

        wp0 = jax.vmap(lambda _: wp_lib.init_waypoints())(jnp.arange(n))
        ro = self.baseline.rollout(m.agent, key, hp, random_actions=random_phase,
                                   init_state=state0, goal_fn=goal_fn, goal_carry=wp0,
                                   explore=explore)
        return ro, plan

    # ------------------------------------------------------------------ image pieces
    def _node_states(self, m: MemberState):
        """(N, state_size) states of the graph's nodes (their codes' landmarks)."""
        return m.images.landmarks.state[jnp.maximum(m.graph.node_code, 0)]

    def _embedded(self, m: MemberState):
        """The graph with its node images replaced by ``agent.embed`` vectors (each node image
        encoded once) and the matching distance callable."""
        ge = m.graph.replace(nodes=self.agent.embed(m.agent, m.graph.nodes))
        return ge, lambda a, b: self.agent.distance_from_embeddings(m.agent, a, b)

    def _choose_goals_image(self, m: MemberState, key, hp, state0, random_phase):
        """Step 1 for images: a landmark (image and state) by Eq. 5, the final goal with
        probability alpha (every env without curriculum). Returns (goal images, goal states,
        is_final)."""
        cfg, n = self.cfg, self.cfg.num_envs
        final_img, final_state = state0.goal, state0.goal_state
        k_pick, k_mix = jax.random.split(key)
        ge, dist = self._embedded(m)
        e0 = self.agent.embed(m.agent, state0.obs)
        d_start = jax.vmap(lambda e: graph_lib.geodesic_from_start(ge, e, dist,
                                                                   hp["use_graph"],
                                                                   hp["graph_hop_cost"]))(e0)
        g = m.graph
        eta = curr_lib.node_uncertainty(self._visit_counts(m, key, hp), g.node_code, hp["eta_eps"])
        node_states = self._node_states(m)
        pick = lambda k, d: curr_lib.sample_curriculum_goal(k, node_states, g.node_mask, d, eta,
                                                            cfg.top_k, hp["reachable_only"])
        state_c, idx = jax.vmap(pick)(jax.random.split(k_pick, n), d_start)
        img_c = g.nodes[jnp.maximum(idx, 0)]
        if cfg.goal_noise > 0:  # static (ours): the paper's -Viz curriculum goals have none
            state_c, img_c = self._noisy_image_goals(jax.random.fold_in(key, 2), hp, state_c,
                                                     img_c)
        use_final = ((jax.random.uniform(k_mix, (n,)) < m.alpha) | (idx < 0) | random_phase
                     | ~graph_lib.switch_on(hp["curriculum"]))
        img = jnp.where(use_final[:, None, None, None], final_img, img_c)
        return img, jnp.where(use_final[:, None], final_state, state_c), use_final

    def _noisy_image_goals(self, key, hp, states, images):
        """Curriculum-goal noise for images (ours; traced only when ``cfg.goal_noise`` > 0):
        each landmark's x-y moves by uniform noise in +-``hp["goal_noise"]`` (SPEC step 1, as
        for states) and its image is rendered there at the landmark's heading; a move that
        would put the point in a wall (``env.in_free_space``) keeps the landmark as it is,
        since a camera inside a wall shows nothing the agent could reach. Returns (states,
        images)."""
        env = self.env
        noise = jax.random.uniform(key, (states.shape[0], 2), minval=-1.0, maxval=1.0)
        moved = env.goal_noise_xy(states, noise * hp["goal_noise"])
        ok = env.in_free_space(env.xy(moved))
        imgs = env.render_state(moved)
        return (jnp.where(ok[:, None], moved, states),
                jnp.where(ok[:, None, None, None], imgs, images))

    def _plan_image(self, m: MemberState, hp, obs0, goal_img, goal_state):
        """Plans on embeddings; returns the plan with waypoint *images* and their states
        (B, W, state_size) (graph nodes' landmark states, then the goal's)."""
        cfg = self.cfg
        ge, dist = self._embedded(m)
        e0, eg = self.agent.embed(m.agent, obs0), self.agent.embed(m.agent, goal_img)
        plan = jax.vmap(lambda o, g: graph_lib.plan_path(ge, o, g, dist, cfg.max_waypoints,
                                                         hp["planning"],
                                                         hp["graph_hop_cost"]))(e0, eg)
        is_node = plan.node_idx >= 0
        safe = jnp.maximum(plan.node_idx, 0)
        imgs = jnp.where(is_node[..., None, None, None], m.graph.nodes[safe], goal_img[:, None])
        states = jnp.where(is_node[..., None], self._node_states(m)[safe], goal_state[:, None])
        return plan.replace(waypoints=imgs), states

    @staticmethod
    def _with_goal(state0, goal_img, goal_state):
        """Hand image envs a goal: its image (what the policy reads) and its state (what the
        success test reads; ``VisionState.inner.goal``)."""
        return state0.replace(goal=goal_img, inner=state0.inner.replace(goal=goal_state))

    def _refresh_landmarks(self, lm: LandmarkState, vq: VQState, key, cand_img, cand_state):
        """Per code, a random candidate quantised to it (new); else the old landmark if it
        still quantises to its code; else the code has none (``filled`` False)."""
        k = self.cfg.num_codes
        winner = pick_per_code(key, self._quantize(vq, cand_img), k)
        new = winner >= 0
        w = jnp.maximum(winner, 0)
        still = lm.filled & (self._quantize(vq, lm.image) == jnp.arange(k))
        return LandmarkState(image=jnp.where(new[:, None, None, None], cand_img[w], lm.image),
                             state=jnp.where(new[:, None], cand_state[w], lm.state),
                             filled=new | still)

    def _quantize(self, vq: VQState, images):
        return self._map_chunks(lambda x: self.vq.quantize(vq, x)[0], images)

    def _vq_latents(self, vq: VQState, images):
        return self._map_chunks(lambda x: self.vq.encode(vq, x), images)

    @staticmethod
    def _map_chunks(fn, x, chunk: int = 512):
        """fn over the rows of x, ``chunk`` rows at a time (bounded conv activations)."""
        return jax.lax.map(fn, x, batch_size=min(chunk, x.shape[0]))

    def _alpha(self, kl, hp):
        """Eq. 6's mixture weight, or 0 for the "without goal convergence" ablation
        (``hp["goal_convergence"]`` 0)."""
        return jnp.where(graph_lib.switch_on(hp["goal_convergence"]),
                         curr_lib.mixture_alpha(kl, hp["beta"], hp["kappa"]), 0.0)

    def _rebuild_image(self, m: MemberState, key, hp) -> MemberState:
        """Step 5 for images: alpha from the KDE KL on VQ latents (final-goal examples rendered
        and encoded vs recent observations encoded), dead-code resampling, landmark refresh,
        graph over the landmark images, count reset."""
        cfg, env = self.cfg, self.env
        k_kde, k_res, k_cand, k_rs, k_gf, k_lm = jax.random.split(key, 6)
        k_like, k_gf = jax.random.split(k_gf)
        kl = _mean_of_draws(lambda ka, kl, kf: self.image_kl(m, ka, kl, kf, hp),
                            (k_kde, k_like, k_gf), cfg.kde_repeats)
        alpha = self._alpha(kl, hp)
        vq = self._resample_codes(m, m.vq, k_res, k_rs, usage=m.curriculum.counts)
        cand_img, cand_state = self._recent(m, k_cand, cfg.landmark_candidates)
        lm = self._refresh_landmarks(m.images.landmarks, vq, k_lm, cand_img, cand_state)
        emb = self.agent.embed(m.agent, lm.image)
        pairwise = lambda a, b: self.agent.distance_from_embeddings(m.agent, a[:, None], b[None])
        g = graph_lib.build_graph(emb, lm.filled, pairwise, self.max_nodes, hp["cutoff"],
                                  cand_codes=jnp.arange(cfg.num_codes, dtype=jnp.int32),
                                  min_separation=cfg.landmark_min_separation,
                                  hop_cost=hp["graph_hop_cost"])
        safe = jnp.maximum(g.node_code, 0)
        g = g.replace(nodes=jnp.where(g.node_mask[:, None, None, None], lm.image[safe], 0)
                      .astype(jnp.uint8))
        return m.replace(vq=vq, graph=g, alpha=jnp.asarray(alpha, jnp.float32), kl=kl,
                         curriculum=curr_lib.reset_counts(m.curriculum),
                         images=m.images.replace(landmarks=lm))

    def example_plan(self, m: MemberState, key, hp):
        """One planned route from a reset to a final goal, for plots (paper Fig. 6 right):
        (start image, waypoint images (W, ...), number used, their states (W, state_size)).
        ``hp``: this member's hyperparameters (its ``planning`` switch)."""
        s0 = jax.vmap(self.env.reset)(key[None])
        plan, states = self._plan_image(m, hp, s0.obs, s0.goal, s0.goal_state)
        return s0.obs[0], plan.waypoints[0], plan.count[0], states[0]

    # ------------------------------------------------------------------ storage
    def _store(self, m: MemberState, ro) -> MemberState:
        """Step 4: RL buffer, VQ buffer, visit counts of the codes of the new observations."""
        if self.image:  # the VQ buffer is the RL buffer's recent end: nothing to copy
            buf = self.baseline.store(m.buffer, ro)
            codes = self._quantize(m.vq, ro.obs.reshape((-1,) + ro.obs.shape[2:]))
            return m.replace(buffer=buf, curriculum=curr_lib.update_counts(m.curriculum, codes))
        goals = ro.goals
        if self.cfg.stored_goal == "task":  # as image buffers store (config.stored_goal)
            goals = jnp.broadcast_to(ro.task_goal[:, None, :], goals.shape)
        buf = self.buffer.add(m.buffer, ro.obs, ro.actions, goals)
        vb = m.vq_buffer
        n_vq = vb.obs.shape[0]
        # more episodes than the VQ buffer holds (AntUMaze: 28 of 32): keep the last n_vq, so
        # no slot is written twice (the winner of a repeated scatter index is unspecified)
        new = ro.obs[-n_vq:]
        n = new.shape[0]
        slots = (vb.insert_pos + jnp.arange(n, dtype=jnp.int32)) % n_vq
        vb = VQBufferState(obs=vb.obs.at[slots].set(new), insert_pos=(vb.insert_pos + n) % n_vq,
                           size=jnp.minimum(vb.size + n, n_vq))
        codes, _ = self.vq.quantize(m.vq, ro.obs.reshape(-1, ro.obs.shape[-1]))
        cs = curr_lib.update_counts(m.curriculum, codes)
        return m.replace(buffer=buf, vq_buffer=vb, curriculum=cs)

    def _recent(self, m: MemberState, key, n: int):
        """``n`` recent observations (VQ buffer) and, for images, their states (else None)."""
        if self.image:
            return self.buffer.sample_recent(m.buffer, key, n, self.sizes["vq_buffer_episodes"])
        return self._recent_obs(m.vq_buffer, key, n), None

    def _recent_obs(self, vb: VQBufferState, key, n: int):
        """``n`` observations drawn uniformly from the filled part of the VQ buffer."""
        h1 = vb.obs.shape[1]
        k_ep, k_t = jax.random.split(key)
        ep = jax.random.randint(k_ep, (n,), 0, jnp.maximum(vb.size, 1))
        t = jax.random.randint(k_t, (n,), 0, h1)
        return vb.obs[ep, t]

    def image_kl(self, m: MemberState, k_achieved, k_like, k_final, hp):
        """Eq. 6's KL for image envs, one draw: ``kde_samples`` recent images against as many
        final-goal examples, whose states are other recent states moved into the success disc
        (``like=``, as the state path; no MJX reset and settle is traced). ``kde_space``
        "latent": both rendered / taken as images and encoded (VQ z_e); "pixels": the images
        themselves, flattened; "state": their underlying states."""
        cfg, env = self.cfg, self.env
        achieved, achieved_states = self._recent(m, k_achieved, cfg.kde_samples)
        _, like = self._recent(m, k_like, cfg.kde_samples)
        final_states = env.final_goal_samples(k_final, cfg.kde_samples, like=like)
        if cfg.kde_space == "state":
            return self._goal_kl(final_states, achieved_states, final_states,
                                 hp["kde_bandwidth"], hp["alpha_per_goal"])
        if cfg.kde_space == "pixels":
            embed = lambda im: im.reshape(im.shape[0], -1).astype(jnp.float32)
        else:
            embed = lambda im: self._vq_latents(m.vq, im)
        return self._goal_kl(embed(env.render_state(final_states)), embed(achieved),
                             final_states, hp["kde_bandwidth"], hp["alpha_per_goal"])

    def _goal_kl(self, final, achieved, final_states, bandwidth, per_goal):
        """Eq. 6's KL of the final-goal examples ``final`` against the ``achieved`` samples
        (rows of the same space). Envs with one final goal: :func:`curriculum.kde_kl`. n-way
        mazes: the same KL, or with ``per_goal`` on (``alpha_per_goal``, traced 0/1) the
        largest of one KL per final goal, each of the examples placed at that goal (the goal
        nearest to the x-y of ``final_states``, their states) against the same achieved set,
        so that alpha stays low until every goal is covered."""
        goals = np.asarray(self.env.final_goals, np.float32)[:, :2]
        if goals.shape[0] == 1:
            return curr_lib.kde_kl(final, achieved, bandwidth)
        kl, worst = curr_lib.kde_kl_by_goal(final, achieved, final_states[:, :2], goals, bandwidth)
        return jnp.where(graph_lib.switch_on(per_goal), worst, kl)

    def state_kl(self, vb: VQBufferState, k_achieved, k_like, k_final, n: int, bandwidth,
                 repeats: int = 1, per_goal=0.0):
        """Eq. 6's KL for state envs (``_rebuild``'s, and ``benchmarks/kl_noise.py``'s): ``n``
        achieved observations drawn from the VQ buffer against ``n`` final-goal examples,
        other recent observations (drawn with ``k_like``) moved into the success disc.
        ``repeats`` > 1 (``kde_repeats``): the mean of that many such estimates, each from its
        own draws (keys split from the three given). ``per_goal``: ``alpha_per_goal``
        (:meth:`_goal_kl`)."""
        def one(ka, kl, kf):
            achieved = self._recent_obs(vb, ka, n)
            like = self._recent_obs(vb, kl, n)
            final = self.env.final_goal_samples(kf, n, like=like)
            return self._goal_kl(final, achieved, final, bandwidth, per_goal)

        return _mean_of_draws(one, (k_achieved, k_like, k_final), repeats)

    def _rebuild(self, m: MemberState, key, hp) -> MemberState:
        """Step 5: alpha from the KDE KL, dead-code resampling, graph rebuild, count reset."""
        cfg = self.cfg
        k_kde, k_res, k_cand, k_rs, k_gf = jax.random.split(key, 5)
        k_like, k_gf = jax.random.split(k_gf)
        kl = self.state_kl(m.vq_buffer, k_kde, k_like, k_gf, cfg.kde_samples, hp["kde_bandwidth"],
                           cfg.kde_repeats, hp["alpha_per_goal"])
        alpha = self._alpha(kl, hp)
        vq = self._resample_codes(m, m.vq, k_res, k_rs, usage=m.curriculum.counts)
        if cfg.landmarks == "codes":
            cands = self.vq.decode_codes(vq)
            codes = jnp.arange(cfg.num_codes, dtype=jnp.int32)
            # stored_landmarks (traced): per code a recent observation quantised to it
            recent = self._recent_obs(m.vq_buffer, k_cand, cfg.landmark_candidates)
            winner = pick_per_code(k_cand, self.vq.quantize(vq, recent)[0], cfg.num_codes)
            on = graph_lib.switch_on(hp["stored_landmarks"])
            cands = jnp.where(on & (winner >= 0)[:, None], recent[jnp.maximum(winner, 0)], cands)
            valid = ~on | (winner >= 0)
        else:
            replay = self._recent_obs(m.vq_buffer, k_cand, cfg.replay_candidates)
            cands, codes = graph_lib.landmarks_from_replay(self.vq, vq, replay)
            valid = jnp.ones(cands.shape[0], bool)
        pairwise = lambda a, b: self.agent.pairwise_temporal_distance(m.agent, a, b)
        g = graph_lib.build_graph(cands, valid, pairwise, self.max_nodes, hp["cutoff"],
                                  cand_codes=codes, hop_cost=hp["graph_hop_cost"],
                                  min_separation=cfg.landmark_min_separation)
        return m.replace(vq=vq, graph=g, alpha=jnp.asarray(alpha, jnp.float32), kl=kl,
                         curriculum=curr_lib.reset_counts(m.curriculum))

    def _resample_codes(self, m: MemberState, vq, k_obs, k_draw, usage=None):
        """Dead-code resampling (``resample_dead_codes``) of ``vq`` from up to 4,096 recent
        observations (``kde_samples`` of them) of the VQ buffer; ``usage`` as there."""
        recent, _ = self._recent(m, k_obs, min(self.cfg.kde_samples, 4096))
        return self.vq.resample_dead_codes(vq, recent, k_draw, usage=usage)

    def _early_resample(self, m: MemberState, vq, key, hp):
        """``early_resample`` (ours; a traced 0/1, on when > 0.5), run after the first
        iteration's VQ updates: the codes that none of them used are re-drawn from encoder
        outputs of recent observations by the resampling rule (``resample_dead_codes``), so the
        codebook starts from data instead of N(0, 1); off, the first resample is the first
        rebuild's. On an H100, a seed whose first iteration used 1-2 of the 128 codes stayed
        behind in both PointNMaze runs of sessions 2 and 4 (every seed used 2-27 then)."""
        k_obs, k_draw = jax.random.split(key)
        return self._if_on(hp["early_resample"], self._resample_codes(m, vq, k_obs, k_draw), vq)

    def _vq_data_init(self, m: MemberState, vq, key, hp):
        """``vq_data_init`` (ours; a traced 0/1, on when > 0.5), run before the first
        iteration's VQ updates: the codebook becomes encoder outputs of up to 4,096 (``kde_samples``)
        observations of that iteration (``VQVAE.init_codebook_from_data``), the running input
        statistics merged from them first. Off: the N(0, 1) codebook of ``VQVAE.init``."""
        k_obs, k_draw = jax.random.split(key)
        recent, _ = self._recent(m, k_obs, min(self.cfg.kde_samples, 4096))
        return self._if_on(hp["vq_data_init"], self.vq.init_codebook_from_data(vq, recent, k_draw),
                           vq)

    @staticmethod
    def _if_on(flag, new, old):
        """``new`` where the traced 0/1 ``flag`` is on (> 0.5), else ``old`` (alike pytrees)."""
        on = graph_lib.switch_on(flag)
        return jax.tree.map(lambda a, b: jnp.where(on, a, b), new, old)

    def _vq_updates(self, m: MemberState, key, hp, k_periodic=None):
        """The iteration's VQ updates; with ``vq_resample_every`` > 0 they resample the unused
        codes after every so many (keys from ``k_periodic``)."""
        cfg = self.cfg
        vq, met = self.vq.update_steps(
            m.vq, key, self.sizes["vq_updates_per_iter"],
            lambda k: self._recent(m, k, cfg.vq_batch_size)[0], hp["vq_lr"],
            resample_every=cfg.vq_resample_every,
            draw_recent=lambda k: self._recent(m, k, min(cfg.kde_samples, 4096))[0],
            resample_key=k_periodic)
        return vq, jax.tree.map(jnp.mean, met)

    # ------------------------------------------------------------------ one iteration
    def iteration(self, m: MemberState, hp: dict, it: jax.Array, rebuild: jax.Array):
        """One CQM iteration of one member. ``it`` (shared counter) and ``rebuild`` must not be
        vmapped so that the rebuild is a real branch.

        The training episodes (curriculum goals, exploration; random actions in the random
        phase) and the evaluation episodes (final goals, deterministic policy) run as ONE
        rollout over 2 E envs, training envs first (a rollout step is latency-bound on a GPU, so
        this should about halve the rollout time). Hence the evaluation sees the
        agent and graph as they are at the START of the iteration (after the previous
        iteration's updates and rebuild), not after this iteration's: the eval metrics
        (``success``, ``success_any``, ``final_distance``) of iteration t measure what an
        evaluation after iteration t - 1 measured before, and those of the first iteration the
        untrained agent. Training-episode metrics (``train_*``) are unaffected; ``alpha``,
        ``kl``, the graph sizes and the losses are, as before, those after this iteration.
        """
        cfg, env = self.cfg, self.env
        n = cfg.num_envs
        key, k_goal, k_roll, k_rb, k_upd, k_vq, k_eval, k_reset = jax.random.split(m.key, 8)
        random_phase = it < self.sizes["random_iters"]
        # training and evaluation envs reset in one vmapped call (one traced reset: for the
        # image envs a reset renders); the same values as two resets from k_reset and k_eval
        keys = jnp.concatenate([jax.random.split(k_reset, n), jax.random.split(k_eval, n)])
        reset_both = jax.vmap(env.reset)(keys)  # final goals drawn by the env
        state0 = jax.tree.map(lambda x: x[:n], reset_both)
        if self.image:
            goal_img, goals, is_final = self._choose_goals_image(m, k_goal, hp, state0,
                                                                 random_phase)
            start = self._with_goal(state0, goal_img, goals)
        else:
            goals, is_final = self._choose_goals(m, k_goal, hp, state0.obs, state0.goal,
                                                 random_phase)
            start = state0.replace(goal=goals)
        # training envs [0, n) then evaluation envs [n, 2n) (final goals, no exploration, no
        # random actions), in one rollout with the agent and graph of the start of the iteration
        both = jax.tree.map(lambda a, b: jnp.concatenate([a, b[n:]]), start, reset_both)
        explore = jnp.arange(2 * n) < n
        random_actions = explore & random_phase
        ro_both, plan_both = self._rollout(m, k_roll, hp, both, random_actions, explore)
        ro, ev = (jax.tree.map(lambda x: x[:n], ro_both), jax.tree.map(lambda x: x[n:], ro_both))
        plan = jax.tree.map(lambda x: x[:n], plan_both)
        m = self._store(m, ro)
        m = m.replace(agent=self.agent.observe(m.agent, ro.obs, hp))  # norm_from_rollouts
        rebuild_fn = self._rebuild_image if self.image else self._rebuild
        m = jax.lax.cond(rebuild, lambda mm: rebuild_fn(mm, k_rb, hp), lambda mm: mm, m)
        n_upd = self.sizes["updates_per_iter"]
        agent, upd = self.baseline.update_steps(m.agent, m.buffer, k_upd, hp, n_upd,
                                                cfg.batch_size, first_step=it * n_upd,
                                                schedule=cfg.update_schedule)
        # three independent streams: fold_in(k, i) equals split(k, U)[i], so keys folded from
        # the updates' key would repeat update i's batch (the review's find, session 7)
        k_vq, k_vq_init, k_vq_resample = jax.random.split(k_vq, 3)
        m = m.replace(vq=jax.lax.cond(it == 0, lambda v: self._vq_data_init(m, v, k_vq_init, hp),
                                      lambda v: v, m.vq))
        k_periodic = None
        if cfg.vq_resample_every:  # a key of its own (off: the streams as before the option)
            k_vq_resample, k_periodic = jax.random.split(k_vq_resample)
        vq, vq_met = self._vq_updates(m, k_vq, hp, k_periodic)
        vq = jax.lax.cond(it == 0, lambda v: self._early_resample(m, v, k_vq_resample, hp),
                          lambda v: v, vq)
        m = m.replace(key=key, agent=agent, vq=vq, last_goals=goals, last_is_final=is_final)
        if self.image:
            m = m.replace(images=m.images.replace(last_goal_images=goal_img))

        xy = env.xy
        to_final = jnp.min(jnp.linalg.norm(xy(goals)[:, None] - xy(jnp.asarray(env.final_goals))[None],
                                           axis=-1), axis=1)
        train_m = self.baseline.episode_metrics(ro, prefix="train_")
        eval_m = self.baseline.episode_metrics(ev)
        metrics = {**eval_m, **train_m, **{k: v for k, v in upd.items()},
                   **{"vq_" + k: v for k, v in vq_met.items()},
                   "alpha": m.alpha, "kl": m.kl, "graph_nodes": jnp.sum(m.graph.node_mask),
                   "graph_edges": jnp.sum(jnp.isfinite(m.graph.edge_dist)),
                   # the longest finite geodesic between nodes (Eq. 4, + hop cost): a graph
                   # critic that reads far landmarks close shows as a small value
                   "graph_geodesic_max": _max_finite_geodesic(m.graph),
                   "curriculum_goal_distance": jnp.mean(to_final),
                   "final_goal_share": jnp.mean(is_final.astype(jnp.float32)),
                   "waypoints": jnp.mean(plan.count.astype(jnp.float32)),
                   # shares of this iteration's episodes whose goal the graph plan reaches
                   # (not a fallback route to the node nearest it): the curriculum goals, and
                   # the evaluation's final goals; a fragmented graph shows as the latter < 1
                   "goal_reachable": jnp.mean(plan.reachable.astype(jnp.float32)),
                   "eval_goal_reachable": jnp.mean(plan_both.reachable[n:].astype(jnp.float32)),
                   "random_phase": random_phase.astype(jnp.float32)}
        if self.image:  # the rebuild's candidates: graph_nodes below it were dropped by Alg. 2
            metrics["landmarks_filled"] = jnp.sum(m.images.landmarks.filled)
        return m, metrics

    # ------------------------------------------------------------------ a chunk
    def rebuild_due(self, it):
        """Whether iteration ``it`` (0-based) ends with a rebuild (step 5): every
        ``graph_every`` iterations, from the end of the random phase, never at iteration 0."""
        return (((it + 1) % self.cfg.graph_every == 0)
                & (it + 1 >= self.sizes["first_rebuild"]))

    def member_map(self) -> str:
        """``cfg.member_map`` resolved: "map" or "vmap" ("auto": map for image envs)."""
        mode = self.cfg.member_map
        return ("map" if self.image else "vmap") if mode == "auto" else mode

    def per_member(self):
        """``f(members, hparams, it, rebuild) -> (members, metrics)``: one iteration of every
        member, vmapped or (``member_map`` "map") one member after another per device
        (``map_members``, d from ``sharding.member_mesh``)."""
        if self.member_map() == "vmap":
            return jax.vmap(self.iteration, in_axes=(0, 0, None, None))
        d = sharding.member_mesh(self.n_members).devices.size

        def mapped(members, hparams, it, rebuild):
            return map_members(lambda m, h: self.iteration(m, h, it, rebuild),
                               (members, hparams), d)

        return mapped

    def train_chunk(self, state: RunState, hparams: dict):
        """``cfg.iters_per_chunk`` iterations of every member in one ``lax.scan``.

        ``hparams``: dict of float32 arrays of shape (n_members,). Returns (state, metrics) with
        metrics stacked as (iters_per_chunk, n_members).
        """
        cfg = self.cfg
        per_member = self.per_member()

        def body(carry, _):
            members, it = carry
            members, met = per_member(members, hparams, it, self.rebuild_due(it))
            return (members, it + 1), met

        with self.precision():
            (members, it), metrics = jax.lax.scan(body, (state.members, state.iteration), None,
                                                  length=cfg.iters_per_chunk)
        env_steps = state.env_steps + cfg.iters_per_chunk * self.sizes["steps_per_iter"]
        metrics["env_steps"] = (state.env_steps + self.sizes["steps_per_iter"]
                                * (jnp.arange(cfg.iters_per_chunk, dtype=jnp.int32) + 1))
        return RunState(members=members, iteration=it, env_steps=env_steps), metrics


def map_members(fn, xs, d: int = 1):
    """``vmap(fn)(*xs)`` computed one member after another (``lax.map``) on each of ``d``
    devices: with the n members in d contiguous blocks of n / d (as ``sharding`` places them,
    device k holding block k), scan step j takes member j of every block, vmapped over the d
    blocks (the partitioner gives each device its own), so no device waits on another's.
    ``d`` = 1: a plain ``lax.map``. ``xs``: a tuple of pytrees with leading member axis n."""
    n = jax.tree.leaves(xs)[0].shape[0]
    if d < 1 or n % d:
        raise ValueError(f"d must be >= 1 and divide the {n} members, got {d}")
    if d == 1:
        return jax.lax.map(lambda a: fn(*a), xs)
    q = n // d

    def split(x):  # (n, ...) -> (q, d, ...)
        return jnp.swapaxes(x.reshape((d, q) + x.shape[1:]), 0, 1)

    def join(x):  # (q, d, ...) -> (n, ...)
        return jnp.swapaxes(x, 0, 1).reshape((n,) + x.shape[2:])

    out = jax.lax.map(lambda a: jax.vmap(fn)(*a), jax.tree.map(split, xs))
    return jax.tree.map(join, out)


def pick_per_code(key, codes: jax.Array, k: int) -> jax.Array:
    """For each of ``k`` codes, the index of one row of ``codes`` (M,) equal to it, drawn
    uniformly (the row with the largest uniform draw), or -1 where no row has that code."""
    m = codes.shape[0]
    u = jax.random.uniform(key, (m,))
    best = jax.ops.segment_max(u, codes, num_segments=k)
    return jax.ops.segment_max(jnp.where(u == best[codes], jnp.arange(m), -1), codes,
                               num_segments=k)


def _mean_of_draws(estimate, keys, repeats: int):
    """``estimate(*keys)``, or with ``repeats`` > 1 the mean of ``repeats`` estimates, each from
    keys split from ``keys``, one after another (``lax.map``: the memory of one). Eq. 6's KL
    (``kde_repeats``): the mean keeps the estimator's expectation, so beta's threshold reads the
    same, and divides its variance by ``repeats``."""
    if repeats == 1:
        return estimate(*keys)
    split = tuple(jax.random.split(k, repeats) for k in keys)
    return jnp.mean(jax.lax.map(lambda ks: estimate(*ks), split))


def _max_finite_geodesic(g) -> jax.Array:
    """The largest finite geodesic between two of the graph's nodes (0 without a pair)."""
    pair = g.node_mask[:, None] & g.node_mask[None, :]
    return jnp.max(jnp.where(pair & jnp.isfinite(g.geodesic), g.geodesic, 0.0))


def make_vq(cfg: Config, env):
    """The config's VQ-VAE for ``env``: the conv one for image envs, else the MLP one."""
    if is_image_env(env):
        return make_vqvae(env.observation_size, cfg.num_codes, cfg.code_dim, encoder="conv",
                          image_shape=tuple(env.observation_shape), upsample=cfg.vq_upsample,
                          conv_dtype=cfg.conv_dtype, conv_impl=cfg.conv_impl)
    return make_vqvae(env.observation_size, cfg.num_codes, cfg.code_dim, cfg.vq_hidden)


def make_train(cfg: Config, env, n_members: int | None = None) -> Trainer:
    """Bind config and env into a :class:`Trainer` (validates the config first)."""
    validate(cfg, env.horizon)
    sizes = derived(cfg, env.horizon)
    image = is_image_env(env)
    shape = tuple(env.observation_shape) if image else None
    if image != config_lib.is_image_env(cfg.env):
        raise ValueError(f"env: {env!r} and config env {cfg.env!r} disagree on image observations")
    agent = make_agent(cfg.agent_kind, env.observation_size, env.action_size, env.action_low,
                       env.action_high, hidden=cfg.hidden, gamma=cfg.gamma,
                       actor_every=cfg.actor_every, target_every=cfg.target_every,
                       init_alpha=cfg.sac_init_alpha, image_shape=shape,
                       encoder_features=cfg.encoder_features,
                       encoder_filters=cfg.encoder_filters,
                       encoder_strides=tuple(cfg.encoder_strides),
                       fuse_critics={"on": True, "off": False}.get(cfg.fuse_critics),
                       activation_dtype=cfg.activation_dtype, conv_dtype=cfg.conv_dtype,
                       image_shift=cfg.image_shift, conv_impl=cfg.conv_impl)
    if image:
        buffer = make_image_buffer(
            cfg.buffer_size, env.horizon, shape, env.state_size, env.action_size,
            step_goal_render=env.render_state if cfg.stored_goal == "conditioned" else None)
    else:
        buffer = make_buffer(cfg.buffer_size, env.horizon, env.observation_size, env.action_size)
    vq = make_vq(cfg, env)
    baseline = make_baseline(env, agent, buffer, cfg.num_envs, sizes["updates_per_iter"],
                             cfg.batch_size, sizes["random_iters"], cfg.her_future_cap,
                             cfg.her_redraw_reached)
    return Trainer(cfg=cfg, env=env, agent=agent, buffer=buffer, vq=vq, baseline=baseline,
                   sizes=sizes, n_members=n_members or cfg.seeds, image=image)
