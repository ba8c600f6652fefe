"""Training configuration: one frozen dataclass, presets in ``configs/*.yaml``, validation.

Fields split into *static* ones (shapes, capacities, counts, modes: they fix the compiled
program) and *traced* ones (the scalars in :data:`TRACED`: learning rates, noise, thresholds,
beta, kappa, the 0/1 ablation switches of :data:`SWITCHES`, ...), which travel as a pytree of
float32 scalars so that a sweep can ``vmap`` them with no code change (so the full method and
its ablations can be members of one program). Every constraint is checked on the host by
:func:`validate` before anything is traced, and raises ``ValueError`` naming the field and the
value.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import yaml

CONFIG_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "configs")

# Scalars that may be traced (and swept with vmap). Everything else is static.
TRACED = ("actor_lr", "critic_lr", "vq_lr", "tau", "expl_noise", "random_eps", "policy_noise",
          "noise_clip", "action_l2", "sac_init_alpha", "sac_alpha_lr", "sac_target_entropy",
          "her_ratio", "graph_her_ratio", "cutoff", "beta", "kappa", "goal_noise", "eta_eps",
          "kde_bandwidth", "reachable_only", "early_resample", "vq_data_init", "start_landmark",
          "recent_counts", "waypoint_radius", "curriculum", "use_graph", "planning",
          "goal_convergence", "norm_from_rollouts", "stored_landmarks", "graph_reach_terminal",
          "agent_reach_terminal", "alpha_per_goal", "graph_hop_cost", "graph_random_goals",
          "goal_noise_free_space", "explore_after_reach")

# The paper's ablation switches (Fig. 9): traced floats, 1 = on (the full method), 0 = ablated.
# YAML/CLI also read true/false/yes/no/on/off for them; any other value than 0 or 1 is refused.
SWITCHES = ("curriculum", "use_graph", "planning", "goal_convergence")
# matmul_precision -> the dot algorithm set around the trainer's tracing (None: JAX's default)
MATMUL_PRECISIONS = {"default": None, "bf16": "BF16_BF16_F32", "tf32": "TF32_TF32_F32",
                     "f32": "F32_F32_F32"}
# activation_dtype names (agents.make_agent maps them to jnp dtypes)
ACTIVATION_DTYPES = ("float32", "bfloat16")
# conv_impl names (networks.conv2d: nn.Conv, or networks.MatmulConv; "auto": resolve_conv_impl)
CONV_IMPLS = ("auto", "xla", "matmul")


def resolve_conv_impl(name: str) -> str:
    """``conv_impl`` "auto": "matmul" on a CPU backend (2-core CPU, session 38: 24-30x faster
    than XLA's CPU convolutions for one -Viz member, benchmarks/results/conv_impl_speed_cpu.md),
    "xla" elsewhere (not timed on a GPU yet); other names as they are."""
    if name != "auto":
        return name
    import jax  # the backend's name only: nothing is traced
    return "matmul" if jax.default_backend() == "cpu" else "xla"


@dataclasses.dataclass(frozen=True)
class Config:
    """Every hyperparameter of a CQM run (SPEC section 2 for the paper's values)."""

    # --- what to train
    env: str = "PointNMaze"
    agent: str = "auto"  # td3 | sac | auto (TD3 for point envs, SAC for ant envs, as the paper)
    env_steps: int = 200_000  # total per seed
    num_envs: int = 16  # parallel envs per seed (E)
    iters_per_chunk: int = 10  # CQM iterations per compiled lax.scan chunk
    horizon: int = 0  # episode length; 0 keeps the env's own (the paper's)
    image_size: int = 64  # image envs (-Viz): square image side in pixels (multiple of 16)
    # image envs (ours; static): the heading a final goal's image is rendered with, "zero"
    # (facing +x, as the env's final_goals hold it; what sessions 35-38 ran) or "random"
    # (uniform per episode). Why: PointNMaze-Viz's ego camera at the goal (0, 8) facing +x
    # looks back down the top corridor, while the agent arrives facing -x, at the dead end's
    # wall; that view is the more ambiguous one (44 % of its 16 nearest views by pixels lie
    # within 2 of the goal, 85 % for the goal at uniform headings; session 39,
    # benchmarks/results/goal_view_ambiguity_pointn_viz_cpu.md). "random" shows the goal's
    # place from every side as the agent's images do. The success test reads the x-y only.
    goal_heading: str = "zero"
    # image envs with an ego camera (PointNMaze-Viz; ours; static): the camera's pose, the
    # env's own by default (height 1 of the walls' 2, 20 degrees below the horizon, a 90-degree
    # field of view). SPEC and the paper say only "ego-centric camera". Why configurable: on
    # the CPU's offline probe (session 53, benchmarks/results/offline_probe_pointn_viz_camera_
    # cpu_session53/) the critic reads the maze distance between views of different episodes
    # far better from a camera above the walls (height 4, tilt 60) than from the env's own.
    camera_height: float = 1.0
    camera_tilt_deg: float = 20.0
    camera_fov_deg: float = 90.0
    # "ego" turns with the agent's heading (the env's own); "track" (MuJoCo's camera mode of
    # that name; ours, session 54) rides on the agent with the same pose but looks along the
    # world's +y whatever the agent's heading, and sees the agent's heading arrow: a place then
    # looks the same from any heading (envs_mjx/render.py).
    camera_mode: str = "ego"
    # --- agent (static)
    hidden: tuple = (256, 256, 256)
    batch_size: int = 1024
    buffer_size: int = 2_500_000  # transitions
    updates_per_step: float = 1.0  # gradient steps per env step collected
    gamma: float = 0.99
    actor_every: int = 2
    target_every: int = 10
    random_episodes: int = 20  # initial random rollouts (per seed, over all its envs)
    her_future_cap: int = 150
    # Redraws of a relabelled agent goal that the transition's start already reaches (ours; 0:
    # the paper's HER). A still agent's future goals are all reached at once, so they teach
    # standing still; cqm_jax/buffer.py's module doc has the rule. Static (sets shapes).
    her_redraw_reached: int = 0
    # The goal a non-relabelled agent sample keeps (ours; static): "conditioned" = the goal the
    # agent acted on at that step (with planning, the waypoint it chased), what the state
    # buffer has always stored; "task" = the episode's task goal (curriculum or final goal),
    # what the image buffer has stored by default (docs/VISION.md "Buffer"); "auto" =
    # conditioned for state envs, task for image envs. Image buffers with "conditioned" keep the
    # state of each step's goal and render its image when sampled (cqm_jax/buffer.py).
    stored_goal: str = "auto"
    # how each iteration's agent updates decide the actor step (same updates either way):
    # "unrolled" scans blocks of actor_every updates, the actor fixed at trace time; "cond" uses
    # a lax.cond per update. H200, PointNMaze: 0.375 vs 0.552 ms per update
    # (benchmarks/results/component_speed_h200.md)
    update_schedule: str = "unrolled"
    # state envs: the agent and graph critics' TD steps as one vmap over the stacked pair (same
    # updates, a third fewer matmul launches); image envs: each (observation, goal) pair through
    # an encoder in one call (6 encoder calls a TD3 update instead of 12; session 36). "auto":
    # on for GPUs, off on CPUs (there the batched matmuls were slower: 61 vs 48 ms per
    # PointNMaze update on 2 cores; stacked, a -Viz update at batch 128 took 15.1-16.1 s against
    # 9.9-10.1 s, benchmarks/results/agent_pair_speed_cpu.md); "on" | "off"
    fuse_critics: str = "auto"
    # matmul and conv precision of every network inside the trainer (ours; static). "default":
    # JAX's choice; "bf16": bfloat16 inputs with float32 accumulation (XLA's BF16_BF16_F32 dot
    # algorithm); "tf32": TF32 tensor cores (TF32_TF32_F32; GPUs only, XLA's CPU backend has
    # no such algorithm); "f32": true float32 (F32_F32_F32). The KDE's kernel matrix and the
    # VQ-VAE's nearest-code distances keep HIGHEST whatever this is. Measured on an H100 (session 6): at 16 members tf32 and bf16
    # change the trainer's speed by -2 % and +3 %: JAX's default already runs float32 matmuls
    # on TF32 tensor cores there.
    matmul_precision: str = "default"
    # dtype of the actor's and critics' hidden activations (ours; static): "float32" or
    # "bfloat16" (parameters, Adam, the first layer's matmul, the output layers, losses,
    # targets and bias-gradient sums stay float32; networks.MLP). Why: a 16-member PointNMaze
    # chunk keeps the H100 busy all the time and its agent update moves ~0.7 GB per member
    # (XLA cost analysis, benchmarks/update_cost.py), so at 16 members it is bound by memory
    # bandwidth, and bfloat16 activations halve the largest tensors it moves.
    activation_dtype: str = "float32"
    # image envs (ours; static): the computation dtype of every convolution, the critics'
    # encoders' and the conv VQ-VAE's: "float32" or "bfloat16" (parameters, Adam, the Dense
    # layers after and before the convs, the codebook, losses and targets stay float32). Why:
    # a -Viz trainer step is bound by its two conv updates (H100, session 37: 2.25 ms the
    # agent's, 1.15 ms the VQ-VAE's, 3.40 ms an env step), and they run float32 / TF32 kernels.
    conv_dtype: str = "float32"
    # image envs (ours; static): DrQ's random shift (Kostrikov et al. 2020) on every image an
    # agent update reads (observations, next observations, goals of both critics' batches):
    # edge-pad by this many pixels, crop back at a random offset per image; 0 (default): off,
    # the images as rendered. Why: DrQ found pixel actor-critics learn far faster with it; the
    # -Viz runs without it (sessions 37-38) had not reached the goal by 115k env steps.
    image_shift: int = 0
    # image envs (ours; static): how every convolution runs, "xla" (nn.Conv, cuDNN on GPUs) or
    # "matmul" (networks.MatmulConv: strided slices and one matmul, the same parameters). Why:
    # vmapped over members with their own kernels, nn.Conv becomes a grouped convolution that
    # cost 9.5-14x one member for 4 members on an H200 (session 35), so image members run one
    # after another (member_map "auto"); as matmuls they vmap into batched matmuls. "matmul"
    # with member_map "vmap" is the pair to time (benchmarks/vq_conv_speed.py *_matmul).
    # "auto" (default): "matmul" on CPUs, where XLA's convolutions were 24-30x slower for one
    # member (session 38), "xla" on GPUs (unmeasured there); resolve_conv_impl.
    conv_impl: str = "auto"
    # image envs (ours): the critics' conv encoder (DrQ / SAC-AE style)
    encoder_features: int = 50
    encoder_filters: int = 32
    encoder_strides: tuple = (2, 2, 2, 1)
    # image envs (ours): the conv VQ-VAE decoder's upsampling, "subpixel" (3x3 conv to 4x the
    # channels + depth_to_space) or "transpose" (4x4 stride-2 transposed convs, the default to
    # session 34). H200, batch 128, one VQ-VAE update (benchmarks/vq_conv_speed.py, session 35):
    # 1.14 vs 4.32 ms for one member, 10.7 vs 16.0 ms for 4 vmapped members.
    vq_upsample: str = "subpixel"
    # how a chunk runs its members (ours; static): "vmap" batches them into one program step,
    # "map" runs them one after another (lax.map) inside the same compiled chunk, "auto": map
    # for image envs, vmap for state envs. Why: vmapping a convolution whose weights differ per
    # member turns it into a grouped convolution, which cuDNN runs far slower than the plain
    # one: on an H200 (session 35) one PixelEncoder forward+backward took 0.445 ms for one
    # member and 6.41 ms for 4 vmapped members (14x), the sub-pixel VQ-VAE update 1.14 vs
    # 10.7 ms (9.5x). The values are the same either way (tests/test_member_map.py).
    member_map: str = "auto"
    # image envs (ours): where Eq. 6's KDE lives. "latent" (SPEC's choice: the conv VQ-VAE's
    # z_e of the rendered final-goal examples and of recent images), "pixels" (the flattened
    # images) or "state" (the images' underlying 6-d states, as the state envs; privileged
    # information, used by alpha only). Session 35's CPU calibration
    # (benchmarks/results/kde_calibration_point*_viz_cpu.md): the latent KL hardly moves with
    # coverage in either -Viz env (PointNMaze-Viz 68 with the whole route covered, 82 with 3 of
    # its 7 cells; bandwidth 0.1, an encoder trained 300 updates); on PointSpiralMaze-Viz's
    # top-down images the pixel KL at bandwidth 1.0 reads 1,704 covered (alpha 1 at the paper's
    # -3 / 2e-3) and > 5e12 one cell short (alpha 0), on PointNMaze-Viz's ego view it does not
    # separate; the state KL does in both (use the state envs' beta -20, kappa 1 with it).
    kde_space: str = "latent"
    # --- agent (traced)
    # SAC's temperature at initialisation (ours; traced since session 21, so held temperatures
    # sweep in one program: it sets each member's initial log-alpha, which then adapts at
    # sac_alpha_lr towards entropy -action_size). The paper gives none; 1.0 is
    # Stable-Baselines3's "auto" start (CURROT's SAC), pytorch_sac starts at 0.1.
    sac_init_alpha: float = 1.0
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    tau: float = 0.005  # Polyak 0.995
    # 1 (ours, the default since session 11): the agent's observation normaliser merges each
    # collected observation once, after its rollout (agents.Agent.observe); 0: every update
    # merges its batch's obs, so replayed early data dominate the statistics (weight ~ the
    # harmonic number of the iterations since) and positions past ~5 early std clip.
    norm_from_rollouts: float = 1.0
    expl_noise: float = 0.1
    random_eps: float = 0.2
    policy_noise: float = 0.05
    noise_clip: float = 0.5  # TD3 target-noise clip (unit actions)
    action_l2: float = 0.01
    # SAC's temperature: learnt towards the target entropy -|A| at this rate; 0 keeps it fixed
    # at sac_init_alpha (ours; session 18: on the CPU's small AntUMaze setup the learnt one fell
    # to ~2e-4 by 100k env steps and the ant then moved less than at random, a fixed 0.1 kept
    # random-level motion; benchmarks/results/antumaze_cpu_small_session18)
    sac_alpha_lr: float = 3e-4
    # SAC's target entropy per action dimension (ours): the temperature is learnt towards
    # sac_target_entropy * |A| (-1: the usual -|A|). Nats of the tanh-Gaussian in unit actions,
    # so it must lie below log 2 (the uniform's); higher keeps the policy wider.
    sac_target_entropy: float = -1.0
    her_ratio: float = 0.8
    graph_her_ratio: float = 1.0
    # ours (session 44), 0 = off (the paper's HER): the share of the graph critic's batch whose
    # goal is an observation drawn uniformly from the whole buffer (any episode, any step; HER's
    # "random" strategy, cqm_jax.buffer) instead of its HER goal. HER "future" pairs an
    # observation only with later ones of its own episode, while the landmark graph's edges
    # join nodes of different episodes: pairs the critic never trained on. Traced (sweepable).
    graph_random_goals: float = 0.0
    # --- VQ-VAE
    num_codes: int = 128
    code_dim: int = 64
    vq_hidden: tuple = (256, 256)
    vq_buffer_size: int = 10_000
    vq_batch_size: int = 1024
    vq_updates_per_step: float = 1.0
    vq_lr: float = 1e-3
    # --- graph and curriculum
    max_nodes: int = 300
    # Alg. 2 as the paper writes it selects the requested number of nodes (here up to max_nodes)
    # with no early stop: the default -1 (any negative value) does that. 0 or more is ours
    # (session 49): sampling stops once the farthest remaining candidate lies within this
    # TemporalDist of a selected node. At 0 that drops only candidates read at 0, but
    # TemporalDist is clamped at 0 wherever the graph critic's Q >= 0, and on
    # PointSpiralMaze-Viz 21-95 % of the rebuilds of every GPU run then kept < 40 of ~125
    # landmarks (benchmarks/results/graph_node_collapse_session49.md). 0 was the default
    # until session 50: the results before it ran at 0 (--landmark-min-separation 0 reproduces
    # them). Static.
    landmark_min_separation: float = -1.0
    max_waypoints: int = 32
    # SPEC step 3: the agent moves on to the next waypoint when its x-y is within this of the
    # waypoint's, whatever the env's success radius (1.0 for the ant mazes). Traced.
    waypoint_radius: float = 0.5
    # M: iterations between graph rebuilds. The paper (one env) rebuilds every M = 5 episodes;
    # one iteration here is num_envs episodes (32 in the presets), so 1 is the nearest (a
    # rebuild every 32 episodes). 5 was the default until session 8: a rebuild every 160
    # episodes, 56k env steps in AntUMaze.
    graph_every: int = 1
    top_k: int = 20
    cutoff: float = 10.0
    # SPEC step 1's uniform x-y noise on curriculum goals. Image envs (ours; the paper's -Viz
    # presets have none, and so do ours): a value > 0 (static switch, then traced) moves each
    # landmark's state and renders its image there (Trainer._noisy_image_goals).
    goal_noise: float = 2.0
    # 1 (ours, session 46; state point mazes, traced): a noisy curriculum goal whose x-y lies in
    # a wall (``env.in_free_space`` false) keeps its landmark unmoved, the rule the image envs
    # always apply (Trainer._noisy_image_goals: a camera inside a wall shows nothing reachable);
    # 0 (the default, SPEC step 1): the noise moves the goal wherever it lands, walls included.
    # Why: the state spiral learns and the -Viz spiral stalls with its agent reaching its
    # curriculum goals (62-100 % against 6-50 %); this rule is the one difference of the goal
    # choice between the two that session 45's state-side copies kept. Measured (CPU, one seed,
    # session 45's -Viz settings on states): at 1 the agent reached 19-94 % of its goals and
    # crossed 0.9 at 80k (92k at 0): not what stalls the -Viz spiral
    # (benchmarks/results/pointspiral_cpu_free_space_noise_session46).
    goal_noise_free_space: float = 0.0
    # Ours (session 47; 0, the default, is the paper's agent): the share of training episodes
    # (drawn per episode and env) that act uniformly at random from the step after they first
    # reach their goal (curriculum or final) to the episode's end, instead of staying there
    # (Go-Explore's "return, then explore"). Evaluation episodes never do. Why: on the -Viz
    # spiral (H100, session 47) the policy reached every goal along the maze up to its training
    # episodes' frontier (geodesic 20.1 of 28.6 from the start) and none 1.7 beyond it, with or
    # without plans, while its episodes spent the rest of their 250 steps at the curriculum
    # goal they had reached: an image goal off the visited region is one the policy cannot
    # read, so new ground comes only from what the episodes do after reaching
    # (benchmarks/results/pointspiralmaze_viz_h100_session47_seed3_hop1_topk5).
    explore_after_reach: float = 0.0
    eta_eps: float = 1e-3
    beta: float = -20.0
    kappa: float = 1.0
    kde_bandwidth: float = 0.1
    kde_samples: int = 2000  # achieved observations and final-goal examples for the KDE
    # Eq. 6's KL is the mean of this many Monte-Carlo estimates, each from its own kde_samples
    # draws (ours; the default 4 since session 9, 1 before). The mean keeps the estimate's
    # expectation (beta's threshold reads the same) and divides its variance by kde_repeats.
    # Why: at 2,000 samples 3-16 % of refits of a fixed trained state put alpha below 0.9, at 4
    # repeats none of 32 (std 4.4-7.2 -> 1.6-2.2; benchmarks/results/kl_noise_pointn_cpu_session9.md).
    kde_repeats: int = 4
    # 0 (Eq. 5 as written): start-unreachable nodes count as farthest; 1 (ours) drops them.
    # Measured (benchmarks/results/pointn_h100_session2_ab): 1 starved exploration when the
    # graph was disconnected; 4/4 seeds reached alpha 1 with 0, 2/4 with 1.
    reachable_only: float = 0.0
    # 1 (ours, the default since session 5): after the first iteration's VQ updates, codes none
    # of them used are re-drawn from encoder outputs (the resampling rule), so the codebook
    # starts from data; 0: the first resample is the first rebuild's.
    # Measured (benchmarks/results/pointn_h100_session5_early_resample, paired seeds): with 0 a
    # seed whose VQ used 1 code until the first rebuild needed 192k env steps to 0.9; with 1
    # every seed passed 0.9 by 72k.
    early_resample: float = 1.0
    # > 0 (ours, session 43; 0, the default: off): every iteration's VQ updates also resample,
    # after every vq_resample_every of them (not after the last), the codes unused since the
    # last resample (the resampling rule, from kde_samples recent observations), as codebook
    # restarts do in VQ training (Dhariwal et al. 2020, Lancucki et al. 2020). Why: every -Viz
    # run on a GPU used ~1 code through its first iteration's 4,000 updates, and one
    # PointSpiralMaze-Viz seed kept one code, so one graph node, for its whole run
    # (benchmarks/results/pointspiralmaze_viz_h200_session43_seed0): the codes a resample brings
    # in lose every image to one code again within the next updates (benchmarks/vq_image_warmup.py).
    vq_resample_every: int = 0
    # 1 (ours, the default since session 7): before the first iteration's VQ updates the codebook
    # is set to encoder outputs of that iteration's observations (VQVAE.init_codebook_from_data)
    # instead of starting from N(0, 1); 0: N(0, 1), as before. Why: from N(0, 1) every member's
    # first AntUMaze iteration on an H200 used 1-2 codes, and one seed's encoder collapsed onto
    # one code for the whole run (benchmarks/results/antumaze_h200_session7).
    vq_data_init: float = 1.0
    # 1 (the paper's "add phi(o_0) to the graph", the default since session 7): state envs plan
    # and take Eq. 5's geodesics from psi(phi(o_0)), the start's own landmark; 0 (ours until
    # session 7): from o_0 itself. Image envs always use o_0. Why: the critic reads o_0 -> the
    # first cell of the shortest path (4 steps) 19-67 steps too far (o_0's reset spin against the
    # landmarks' mean one: a pair it never trained on), from psi(phi(o_0)) 2-13 (H200,
    # PointSpiralMaze at 440k, session 7, benchmarks/results/pointspiral_h200_session7).
    start_landmark: float = 1.0
    # 1 (ours, the default since session 8): Eq. 5's N(l_i) counts the codes of the VQ buffer's
    # observations (the recent episodes) under the current codebook (image envs: 1,024 drawn
    # from them); 0: the visits since the last rebuild. Why: the visits restart at 0 at every
    # rebuild, so the first iteration after one picks among the top-k uniformly, and with
    # graph_every 1 every iteration does. The paper: "occurrences of l_i in recent episodes",
    # "re-initialized when the graph is reconstructed".
    recent_counts: float = 1.0
    # 1 (ours; the ant presets' default since session 11): state envs' landmarks are stored
    # real observations, per code one recent observation quantised to it (drawn anew at every
    # rebuild from landmark_candidates of the VQ buffer; a code none of them quantises to is
    # not a node), as the image envs' are (SPEC); 0: the decoded codes psi(e_k) (the paper's
    # state-env landmarks). Why: Eq. 2's raw-space reconstruction weighs each dimension by its
    # spread; the ant's 14 velocities carry most of a random ant's variance and x-y 1-2 %, so
    # its codes split body states and every decoded code sits near the mean position: every
    # landmark within ~1.5 of the start for 291k steps (benchmarks/results/antumaze_h100_session8).
    stored_landmarks: float = 0.0
    # 1 (ours, session 17; the default since session 28): the graph critic's TD target ends at a
    # transition that reaches its goal (y = 0 where the reward is 0), so TemporalDist counts the
    # steps to the first reach, as Eq. 3's derivation (Appendix A.3) assumes; 0 (the paper's
    # reward as SPEC gives it, no termination): y = r + gamma Q' everywhere, so Q(o, g) also
    # counts the steps the policy spends outside the radius after reaching g. Why: HER's future
    # goals are always >= 1 step ahead, so the pair (o, g = o) that every reach bootstraps from
    # is never a training input, and at 0 the critic has a floor: pairs 1 step apart in its own
    # buffer read 10-16 steps in the CPU spiral and 12-19 in Point3WayMaze, above their cutoffs
    # (7, 10), so most edges come from the nearest-neighbour clause and the graphs fall apart
    # (26-54 components); at 1 the critics read 1.3-2.2 steps per unit of the maze's free-space
    # geodesic (the point needs >= 1) and the graphs are whole (benchmarks/inspect_run.py's
    # geodesic check; benchmarks/results/critic_geodesic_point3way_cpu_session28). Learning,
    # CPU small nets, paired seeds: PointNMaze 4 of 4 reach 0.9 against 3 of 4 at 0, at about
    # the same env steps (pointn_cpu_grt_sweep_session28); PointSpiralMaze 6 of 6 by 210k
    # against 2 of 6 (three root seeds: pointspiral_cpu_small_grt_sweep_session28 with its
    # root3/, and session 16-17's pair);
    # Point3WayMaze 4 of 4 reach all three goals (0.96-0.99) against 1 of 4
    # (point3way_cpu_small_session27). On an H200 (spiral preset, 2 seeds an arm, session 17)
    # both reached 0.9. Not measured on the ant mazes (no ant run has learnt with either).
    graph_reach_terminal: float = 1.0
    # 1 (ours, session 24): the same for the agent's critic: its TD target is 0 at a transition
    # that reaches its (HER-relabelled) goal, as a goal-reaching task that ends on success has
    # it (OUTPACE's SAC, the CQM authors' earlier code, ends episodes on success with a
    # terminal critic target); 0 (the default, the paper's reward and SPEC): y = r + gamma Q'
    # everywhere, so the policy is also paid for staying inside the radius after the reach.
    agent_reach_terminal: float = 0.0
    # 1 (ours, session 26): in n-way mazes (Point3WayMaze, Ant2WayMaze) Eq. 6's KL is the
    # largest of one KL per final goal (the examples placed at that goal against the same
    # achieved samples), so alpha stays low until every goal is covered; 0 (the default, the
    # paper's one D_KL(p_gf || p_ag)): one KL over the examples of all goals. No effect with one
    # final goal. Why: in Point3WayMaze the one KL read alpha 1 with 23 of 31 route cells and no
    # goal cell covered; per goal, only at 30-31 (benchmarks/results/kde_calibration_point3way_cpu.md).
    # Measured (CPU small nets, 2 paired seeds, 600k): worse, one goal stayed uncovered and alpha
    # stayed < 0.3, success 0.34 / 0.52 against 0.54 / 0.88
    # (benchmarks/results/point3way_cpu_small_session26).
    alpha_per_goal: float = 0.0
    # added to every edge of the landmark graph when geodesics and routes are summed (Eq. 4, the
    # curriculum's distances from the start, the plans; ours, session 29). TemporalDist reads a
    # goal first reached on step n as n - 1 (rewards are r(o_{t+1}, g); see
    # agents.temporal_distance), so a route of k hops undercounts its steps by k, and with
    # graph_reach_terminal 1 (short edges of 0-1 steps) Floyd-Warshall prefers many short hops:
    # plans hit the waypoint cap. 1 sums step counts (the paper's derivation counts n); 0 (the
    # default): Eq. 4 as written on our distances. The edge rule (cutoff, 1.2 x the row minimum)
    # and the waypoint budgets (distance + 1) are the same either way. Measured (CPU, paired
    # seeds): at 1 plans of 3-11 waypoints instead of the cap 12 (Point3WayMaze's long routes:
    # 6-12 against 12), learning mixed: PointNMaze 3 of 4 seeds reach 0.9 sooner, 1 later
    # (pointn_cpu_hop_sweep_session29); PointSpiralMaze
    # 112k / 176k against 114k / 100k, never / 116k against 110k / 192k
    # (pointspiral_cpu_small_hop_sweep_session29 and its root3/); Point3WayMaze 323k / 214k
    # against 312k / 251k, 322k / 202k against 318k / 144k, all ending at 0.95-0.98
    # (point3way_cpu_small_hop_session30). 6 of 12 paired seeds sooner, 6 later.
    graph_hop_cost: float = 0.0
    # --- ablations (paper Fig. 9): traced 0/1 switches (SWITCHES), so they vmap like a sweep
    curriculum: float = 1.0  # 0: final goal only ("without curriculum")
    use_graph: float = 1.0  # 0: direct TemporalDist instead of geodesic ("without graph")
    planning: float = 1.0  # 0: no waypoints ("without planning")
    goal_convergence: float = 1.0  # 0: alpha = 0 ("without goal convergence")
    landmarks: str = "codes"  # codes | replay ("landmarks from replay buffer")
    replay_candidates: int = 2048
    landmark_candidates: int = 2048  # image envs and stored_landmarks: recent observations
    # scanned per rebuild for each code's stored landmark (a real observation quantised to it)
    # --- run
    seed: int = 0
    seeds: int = 1
    checkpoint_every: int = 10  # chunks
    plot_every: int = 5  # chunks

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    @property
    def agent_kind(self) -> str:
        if self.agent != "auto":
            return self.agent
        return "sac" if self.env.startswith("Ant") else "td3"


FIELDS = {f.name: f for f in dataclasses.fields(Config)}


def is_image_env(name: str) -> bool:
    """The -Viz envs observe images (their success test reads the underlying states)."""
    return name.endswith("-Viz")


# the image envs whose camera rides on the agent, and the modes of such a camera
# (tests/test_vision_trainer.py checks both against envs_mjx, so an env or a mode added there
# cannot be missed here; config imports nothing of envs_mjx)
EGO_CAMERA_ENVS = ("PointNMaze-Viz",)
EGO_CAMERA_FIELDS = {"camera_height": "camera_height", "camera_tilt_deg": "tilt_deg",
                     "camera_fov_deg": "fov_deg", "camera_mode": "camera"}  # field -> env kw
CAMERA_MODES = ("ego", "track")


def _coerce(name: str, value: Any) -> Any:
    """Turn a YAML/CLI value into the field's type, or raise naming the field."""
    default = FIELDS[name].default
    try:
        if name in SWITCHES:  # 0/1 float; booleans and their words read as 1.0 / 0.0
            if isinstance(value, str):
                low = value.strip().lower()
                if low in ("true", "yes", "on"):
                    return 1.0
                if low in ("false", "no", "off"):
                    return 0.0
                return float(low)
            if isinstance(value, (bool, int, float)):
                return float(value)
            raise ValueError
        if isinstance(default, bool):
            if isinstance(value, str):
                low = value.strip().lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError
            if isinstance(value, (bool, int)) and value in (0, 1):
                return bool(value)
            raise ValueError
        if isinstance(default, int):
            if isinstance(value, str):
                value = float(value.replace("_", ""))
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            if isinstance(value, bool):
                raise ValueError
            return int(value)
        if isinstance(default, float):
            if isinstance(value, bool):
                raise ValueError
            return float(value)
        if isinstance(default, tuple):
            if isinstance(value, str):
                value = [v for v in value.replace("x", ",").split(",") if v.strip()]
            return tuple(int(v) for v in value)
        if isinstance(default, str):
            if not isinstance(value, str):
                raise ValueError
            return value
    except (TypeError, ValueError):
        kind = "0/1 or true/false" if name in SWITCHES else type(default).__name__
        raise ValueError(f"{name}: cannot read {value!r} as {kind}") from None
    return value


def coerce_field(name: str, value: Any) -> Any:
    """One YAML/CLI value read as field ``name`` would be (``--sweep`` values of switches)."""
    if name not in FIELDS:
        raise ValueError(f"config: unknown key {name!r}")
    return _coerce(name, value)


def from_dict(d: dict, base: Config | None = None) -> Config:
    """A Config from a mapping; unknown keys are errors."""
    base = base or Config()
    unknown = sorted(set(d) - set(FIELDS))
    if unknown:
        raise ValueError(f"config: unknown keys {unknown}; known keys: {sorted(FIELDS)}")
    return base.replace(**{k: _coerce(k, v) for k, v in d.items()})


def preset_names() -> list[str]:
    return sorted(f[:-5] for f in os.listdir(CONFIG_DIR) if f.endswith(".yaml"))


def load_yaml(path: str) -> dict:
    """Read a YAML mapping with the safe loader."""
    with open(path) as f:
        data = yaml.safe_load(f)
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ValueError(f"config file {path}: expected a mapping of keys to values")
    return data


def load_preset(name: str, _chain: tuple[str, ...] = ()) -> Config:
    """A preset from ``configs/<name>.yaml`` (or a path to a YAML file).

    A file may start from another preset: ``base: NAME`` (a preset name or a YAML path, itself
    loaded this way) gives every key the file does not set, so a variant of a preset names
    only what it changes (``configs/PointSpiralMaze-Viz-explore.yaml``)."""
    path = _preset_path(name)
    if not os.path.exists(path):
        raise ValueError(f"preset: unknown preset {name!r}; known presets: {preset_names()}")
    data = load_yaml(path)
    if "base" not in data:
        return from_dict(data)
    base = data.pop("base")
    if not isinstance(base, str) or not base:
        raise ValueError(f"base: expected a preset name or a YAML path in {path}, got {base!r}")
    key = os.path.realpath(path)
    if key in _chain:
        raise ValueError(f"base: {base!r} in {path} loops back to a file that is already "
                         f"being loaded ({' -> '.join(_chain + (key,))})")
    base_path = _preset_path(base, os.path.dirname(path))  # a path: relative to this file
    if not os.path.exists(base_path):
        raise ValueError(f"base: unknown preset or missing file {base!r} in {path}; "
                         f"known presets: {preset_names()}")
    return from_dict(data, load_preset(base_path, _chain + (key,)))


def _preset_path(name: str, relative_to: str = "") -> str:
    """A YAML path as given (joined to ``relative_to``), else ``configs/<name>.yaml``."""
    if name.endswith((".yaml", ".yml")):
        return os.path.join(relative_to, name)
    return os.path.join(CONFIG_DIR, f"{name}.yaml")


def derived(cfg: Config, horizon: int) -> dict:
    """Counts that follow from the config and the env's horizon."""
    steps_per_iter = cfg.num_envs * horizon
    random_iters = max(1, math.ceil(cfg.random_episodes / cfg.num_envs)) if cfg.random_episodes else 0
    n_iters = max(1, math.ceil(cfg.env_steps / steps_per_iter))
    n_chunks = max(1, math.ceil(n_iters / cfg.iters_per_chunk))
    return dict(
        steps_per_iter=steps_per_iter,
        updates_per_iter=max(1, int(round(cfg.updates_per_step * steps_per_iter))),
        vq_updates_per_iter=max(1, int(round(cfg.vq_updates_per_step * steps_per_iter))),
        random_iters=random_iters,
        # the first rebuild ends the random phase, but never comes before one iteration of
        # updates: a rebuild runs before its iteration's updates (Alg. 1), so one at iteration
        # 0 would build the graph from an untrained critic and the codebook before its data init
        first_rebuild=max(random_iters, 2),
        n_iters=n_chunks * cfg.iters_per_chunk,
        n_chunks=n_chunks,
        buffer_episodes=cfg.buffer_size // horizon,
        vq_buffer_episodes=max(1, cfg.vq_buffer_size // horizon),
    )


def validate(cfg: Config, horizon: int | None = None) -> None:
    """Check every constraint before tracing; raise ValueError naming the field and value."""
    def need(cond, field, why):
        if not cond:
            raise ValueError(f"{field}: {why}, got {getattr(cfg, field)!r}")

    for f in ("env_steps", "num_envs", "iters_per_chunk", "batch_size", "buffer_size",
              "num_codes", "code_dim", "vq_buffer_size", "vq_batch_size", "max_nodes",
              "max_waypoints", "graph_every", "top_k", "seeds", "actor_every", "target_every",
              "her_future_cap", "kde_samples", "kde_repeats", "checkpoint_every", "plot_every",
              "replay_candidates", "image_size", "encoder_features", "encoder_filters",
              "landmark_candidates"):
        need(getattr(cfg, f) > 0, f, "must be a positive integer")
    need(cfg.random_episodes >= 0, "random_episodes", "must be >= 0")
    need(cfg.her_redraw_reached >= 0, "her_redraw_reached", "must be >= 0")
    need(cfg.vq_resample_every >= 0, "vq_resample_every", "must be >= 0 (0: off)")
    need(cfg.stored_goal in ("auto", "conditioned", "task"), "stored_goal",
         "must be 'auto', 'conditioned' or 'task'")
    need(cfg.horizon >= 0, "horizon", "must be >= 0 (0: the env's own)")
    need(len(cfg.encoder_strides) > 0 and all(v > 0 for v in cfg.encoder_strides),
         "encoder_strides", "needs positive strides")
    need(cfg.goal_heading in ("zero", "random"), "goal_heading", "must be 'zero' or 'random'")
    need(cfg.goal_heading == "zero" or is_image_env(cfg.env), "goal_heading",
         f"only image envs (-Viz) render goal images; env {cfg.env!r} has none")
    need(cfg.camera_height > 0, "camera_height", "must be above the floor (> 0)")
    need(-90 < cfg.camera_tilt_deg < 90, "camera_tilt_deg", "must lie in (-90, 90) degrees")
    need(0 < cfg.camera_fov_deg < 180, "camera_fov_deg", "must lie in (0, 180) degrees")
    need(cfg.camera_mode in CAMERA_MODES, "camera_mode", f"must be one of {CAMERA_MODES}")
    for f in EGO_CAMERA_FIELDS:
        need(getattr(cfg, f) == FIELDS[f].default or cfg.env in EGO_CAMERA_ENVS, f,
             f"only envs with an ego camera ({', '.join(EGO_CAMERA_ENVS)}) have one to pose; "
             f"env {cfg.env!r} has none")
    if is_image_env(cfg.env):
        need(cfg.image_size % 16 == 0, "image_size",
             "must be a multiple of 16 (the conv VQ-VAE halves it four times)")
        need(cfg.landmarks == "codes", "landmarks",
             "must be 'codes' for image envs (the replay-landmark ablation is state-only)")
        need(cfg.vq_buffer_size <= cfg.buffer_size, "vq_buffer_size",
             f"must not exceed buffer_size={cfg.buffer_size} for image envs (the VQ buffer is "
             "the recent end of the RL buffer)")
    need(cfg.agent in ("auto", "td3", "sac"), "agent", "must be 'td3', 'sac' or 'auto'")
    need(cfg.landmarks in ("codes", "replay"), "landmarks", "must be 'codes' or 'replay'")
    need(cfg.stored_landmarks == 0 or cfg.landmarks == "codes", "stored_landmarks",
         "must be 0 with landmarks='replay' (stored landmarks replace the decoded codes)")
    need(cfg.fuse_critics in ("auto", "on", "off"), "fuse_critics", "must be 'auto', 'on' or 'off'")
    need(cfg.vq_upsample in ("subpixel", "transpose"), "vq_upsample",
         "must be 'subpixel' or 'transpose'")
    need(cfg.member_map in ("auto", "vmap", "map"), "member_map", "must be 'auto', 'vmap' or 'map'")
    need(cfg.kde_space in ("latent", "pixels", "state"), "kde_space",
         "must be 'latent', 'pixels' or 'state'")
    need(cfg.matmul_precision in MATMUL_PRECISIONS, "matmul_precision",
         f"must be one of {sorted(MATMUL_PRECISIONS)}")
    need(cfg.activation_dtype in ACTIVATION_DTYPES, "activation_dtype",
         "must be " + " or ".join(repr(d) for d in ACTIVATION_DTYPES))
    need(cfg.conv_dtype in ACTIVATION_DTYPES, "conv_dtype",
         "must be " + " or ".join(repr(d) for d in ACTIVATION_DTYPES))
    need(cfg.conv_dtype == "float32" or is_image_env(cfg.env), "conv_dtype",
         f"only image envs (-Viz) have convolutions; env {cfg.env!r} has none")
    need(cfg.conv_impl in CONV_IMPLS, "conv_impl",
         "must be " + " or ".join(repr(d) for d in CONV_IMPLS))
    need(cfg.conv_impl in ("auto", "xla") or is_image_env(cfg.env), "conv_impl",
         f"only image envs (-Viz) have convolutions; env {cfg.env!r} has none")
    need(cfg.conv_impl != "matmul" or cfg.vq_upsample == "subpixel", "conv_impl",
         "'matmul' needs vq_upsample 'subpixel' (transposed convolutions stay nn's)")
    need(isinstance(cfg.image_shift, int) and not isinstance(cfg.image_shift, bool)
         and cfg.image_shift >= 0, "image_shift", "must be an int >= 0")
    need(cfg.image_shift == 0 or is_image_env(cfg.env), "image_shift",
         f"only image envs (-Viz) have images to shift; env {cfg.env!r} has none")
    need(not is_image_env(cfg.env) or 2 * cfg.image_shift < cfg.image_size, "image_shift",
         f"must be below half the image side ({cfg.image_size} pixels)")
    if cfg.matmul_precision == "tf32":
        import jax  # only the backend's name: nothing is traced
        need(jax.default_backend() != "cpu", "matmul_precision",
             "'tf32' needs a GPU (XLA's CPU backend has no TF32 dot algorithm); use 'default'")
    need(cfg.update_schedule in ("unrolled", "cond"), "update_schedule",
         "must be 'unrolled' or 'cond'")
    need(len(cfg.hidden) > 0 and all(h > 0 for h in cfg.hidden), "hidden", "needs positive sizes")
    need(len(cfg.vq_hidden) > 0 and all(h > 0 for h in cfg.vq_hidden), "vq_hidden",
         "needs positive sizes")
    need(0 < cfg.gamma < 1, "gamma", "must lie in (0, 1)")
    need(cfg.updates_per_step > 0, "updates_per_step", "must be positive")
    need(cfg.vq_updates_per_step > 0, "vq_updates_per_step", "must be positive")
    for f in ("actor_lr", "critic_lr", "vq_lr", "kde_bandwidth", "sac_init_alpha"):
        need(getattr(cfg, f) > 0, f, "must be positive")
    need(cfg.sac_alpha_lr >= 0, "sac_alpha_lr", "must be >= 0 (0: a fixed temperature)")
    need(math.isfinite(cfg.sac_target_entropy) and cfg.sac_target_entropy < math.log(2),
         "sac_target_entropy", "must be finite and below log 2 = 0.693 (nats per action "
         "dimension of a distribution on [-1, 1])")
    for f in ("tau", "her_ratio", "graph_her_ratio", "graph_random_goals", "random_eps", "reachable_only",
              "early_resample", "vq_data_init", "start_landmark", "recent_counts",
              "norm_from_rollouts", "stored_landmarks", "graph_reach_terminal",
              "agent_reach_terminal", "alpha_per_goal", "goal_noise_free_space",
              "explore_after_reach"):
        need(0 <= getattr(cfg, f) <= 1, f, "must lie in [0, 1]")
    need(cfg.goal_noise_free_space == 0 or not (is_image_env(cfg.env) or cfg.env.startswith("Ant")),
         "goal_noise_free_space", "is for the state point mazes (image envs always keep a "
         "landmark whose noisy goal lies in a wall; the ant has no free-space test)")
    for f in SWITCHES:
        need(getattr(cfg, f) in (0, 1), f, "must be 0 or 1 (false or true)")
    for f in ("expl_noise", "policy_noise", "noise_clip", "action_l2", "goal_noise", "kappa", "eta_eps"):
        need(getattr(cfg, f) >= 0, f, "must be >= 0")
    need(cfg.cutoff > 0, "cutoff", "must be positive")
    need(math.isfinite(cfg.graph_hop_cost) and cfg.graph_hop_cost >= 0, "graph_hop_cost",
         "must be finite and >= 0 (1: a graph route costs its step count)")
    need(cfg.waypoint_radius > 0, "waypoint_radius", "must be positive")
    need(math.isfinite(cfg.landmark_min_separation), "landmark_min_separation",
         "must be finite (negative: keep every candidate up to max_nodes)")
    need(cfg.max_nodes <= 300 or cfg.landmarks == "replay", "max_nodes",
         "is capped at 300 (paper), raise it only with landmarks=replay")
    need(cfg.top_k <= cfg.max_nodes, "top_k", f"must not exceed max_nodes={cfg.max_nodes}")
    if cfg.landmarks == "codes":
        need(cfg.top_k <= cfg.num_codes, "top_k", f"must not exceed num_codes={cfg.num_codes}")
    if horizon is not None:
        d = derived(cfg, horizon)
        need(cfg.buffer_size >= cfg.num_envs * horizon, "buffer_size",
             f"must hold one iteration of episodes (num_envs * horizon = {cfg.num_envs * horizon})")
        need(cfg.batch_size <= cfg.buffer_size, "batch_size",
             f"must not exceed buffer_size={cfg.buffer_size}")
        need(cfg.vq_buffer_size >= horizon, "vq_buffer_size",
             f"must hold at least one episode (horizon {horizon})")
        need(cfg.kde_samples <= d["vq_buffer_episodes"] * (horizon + 1), "kde_samples",
             f"must not exceed the VQ buffer's {d['vq_buffer_episodes'] * (horizon + 1)} observations")
        need(cfg.max_waypoints >= 2, "max_waypoints", "must be at least 2 (a waypoint and the goal)")
        need(cfg.her_future_cap >= 1, "her_future_cap", "must be >= 1")
