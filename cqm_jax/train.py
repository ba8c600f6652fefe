"""``python -m cqm_jax.train``: train CQM, several seeds (and sweep points) in one program.

The host only loops over compiled chunks (``Trainer.train_chunk``, a ``lax.scan`` over
iterations): after each it logs metrics (JSONL + TensorBoard), updates the progress bar, redraws
the plots and checkpoints every ``--checkpoint-every`` chunks and on Ctrl-C. ``--resume RUN_DIR``
continues from the last checkpoint exactly (the resolved config is read from the run dir);
with ``--env-steps N`` it also extends the run's budget to N env steps per member (the only
config field a resume may change: it sets only the chunk count, not the compiled program).

Members are ablation groups x sweep points x seeds: ``--sweep NAME=V1,V2`` vmaps a traced
hyperparameter, ``--ablations`` adds the paper's four ablations (Fig. 9) next to the full
method (``full``, ``no_curriculum``, ``no_graph``, ``no_planning``, ``no_goal_convergence``), all
in one compiled program.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import numbers
import os
import signal
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs_mjx
from cqm_jax import checkpoint as ckpt
from cqm_jax import config as config_lib
from cqm_jax import sharding
from cqm_jax.config import SWITCHES, TRACED, Config
from cqm_jax.trainer import hparams_from_config, make_train

FIELD_HELP = {
    "env": "environment name (see envs_mjx.list_envs())",
    "agent": "td3, sac or auto (TD3 for point envs, SAC for ant envs, as the paper)",
    "env_steps": "env steps to collect per member (seed or sweep point)",
    "num_envs": "parallel envs per member (E): episodes per iteration",
    "iters_per_chunk": "CQM iterations per compiled chunk (host logs between chunks)",
    "horizon": "episode length override (0: the env's own, as the paper)",
    "image_size": "image envs: image side in pixels (multiple of 16; paper 64)",
    "encoder_features": "image envs: critic conv-encoder output features",
    "encoder_filters": "image envs: critic conv-encoder channels per layer",
    "encoder_strides": "image envs: critic conv-encoder strides, one per 3x3 layer",
    "vq_upsample": "image envs: conv VQ-VAE decoder upsampling, subpixel or transpose (ours)",
    "kde_space": "image envs: Eq. 6's KDE on VQ latents (latent), flat images (pixels) or the images' states (state; ours)",
    "member_map": "members in a chunk: auto (map for image envs, else vmap), vmap (batched), map (one after another; ours)",
    "landmark_candidates": "image envs and stored_landmarks: recent observations scanned per rebuild for landmarks",
    "hidden": "actor/critic hidden sizes, e.g. 256,256,256",
    "batch_size": "RL minibatch size", "buffer_size": "RL replay capacity in transitions",
    "updates_per_step": "gradient steps per env step collected (paper: 1)",
    "gamma": "discount", "actor_every": "actor update every N critic steps",
    "target_every": "target (Polyak) update every N steps",
    "random_episodes": "initial episodes with random actions",
    "her_future_cap": "HER future window in steps (paper 150)",
    "her_redraw_reached": "redraws of a relabelled agent goal the start already reaches (0: paper)",
    "stored_goal": "goal of a non-relabelled agent sample: conditioned (acted on at t, the waypoint), task (the episode's goal, as image buffers store), auto (state: conditioned, image: task); ours",
    "actor_lr": "actor learning rate", "critic_lr": "critic learning rate (also graph critic)",
    "tau": "Polyak rate (1 - 0.995)", "expl_noise": "TD3 Gaussian exploration noise (x a_max)",
    "random_eps": "TD3 share of uniform-random actions", "policy_noise": "TD3 target-policy noise",
    "noise_clip": "TD3 target-noise clip",
    "action_l2": "TD3 actor action L2 penalty", "sac_alpha_lr": "SAC temperature learning rate",
    "sac_init_alpha": "SAC temperature at initialisation (ours; sweepable; 1.0 as SB3's auto)",
    "sac_target_entropy": "SAC target entropy per action dimension (ours; -1: -|A|)",
    "her_ratio": "HER relabel ratio, agent critic", "graph_her_ratio": "HER ratio, graph critic",
    "graph_random_goals": "share of the graph critic's goals drawn from any episode of the buffer (HER 'random'; ours, 0 = off)",
    "goal_noise_free_space": "1: a noisy curriculum goal in a wall keeps its landmark, as image envs do (state point mazes; ours, 0 = SPEC)",
    "explore_after_reach": "share of training episodes acting at random after they first reach their goal (ours, Go-Explore style; 0 = the paper's agent)",
    "num_codes": "VQ-VAE codebook size k", "code_dim": "VQ-VAE code dimension",
    "vq_hidden": "VQ-VAE MLP hidden sizes", "vq_buffer_size": "VQ buffer (recent) in transitions",
    "vq_batch_size": "VQ-VAE minibatch", "vq_updates_per_step": "VQ-VAE steps per env step",
    "vq_lr": "VQ-VAE learning rate",
    "update_schedule": "unrolled (actor step fixed at trace time) or cond (lax.cond per update)",
    "fuse_critics": "agent + graph critic TD steps as one vmap (state envs), (obs, goal) pairs through one encoder call (image envs); same updates: auto (GPU on, CPU off), on, off",
    "matmul_precision": "networks' matmuls/convs: default (JAX's), bf16 (bf16 in, f32 accumulate), tf32 (GPU only), f32 (true float32); ours",
    "activation_dtype": "actor/critic hidden layers after the first: float32, or bfloat16 (params, Adam, first/output layers, losses stay float32); ours",
    "conv_impl": "image envs: how convolutions run, auto (matmul on CPUs, xla elsewhere), xla (nn.Conv) or matmul (strided slices + one matmul, the same parameters; vmaps over members as batched matmuls); ours",
    "goal_heading": "image envs: heading of the final goal's rendered image, zero (facing +x) or random (uniform per episode); ours",
    "camera_height": "ego-camera envs (PointNMaze-Viz): camera height, the walls are 2 (env's own 1.0); ours",
    "camera_tilt_deg": "ego-camera envs: camera pitch below the horizon in degrees (env's own 20); ours",
    "camera_fov_deg": "ego-camera envs: field of view in degrees (env's own 90); ours",
    "camera_mode": "ego-camera envs: ego (turns with the agent's heading, the env's own) or track (same pose, looks along world +y whatever the heading, sees the agent); ours",
    "image_shift": "image envs: DrQ random shift, pixels of edge padding before a random crop of every image an agent update reads (0: off); ours",
    "conv_dtype": "image envs: every convolution's computation dtype (critic encoders, conv VQ-VAE): float32, or bfloat16 (params, Adam, Dense layers, codebook, losses stay float32); ours",
    "max_nodes": "landmark graph capacity (paper 300)",
    "landmark_min_separation": "farthest-point sampling's early stop: negative (the default, -1) none, every candidate up to max_nodes as the paper's Alg. 2; 0 or more (ours) stops when the farthest candidate left is within this TemporalDist of a node (at 0 also where the critic's Q >= 0 clamps far pairs to 0; the default until session 50)",
    "max_waypoints": "waypoint slots per plan (goal included)",
    "graph_every": "M: iterations between alpha refits / graph rebuilds",
    "top_k": "curriculum: top-k landmarks by geodesic distance (ours: 20)",
    "waypoint_radius": "x-y distance at which a waypoint counts as reached (SPEC 0.5)",
    "graph_hop_cost": "added to each graph edge in geodesics and routes: 1 sums step counts (TemporalDist reads n - 1 for n steps); 0: Eq. 4 on the distances (ours, session 29)",
    "cutoff": "edge cutoff in temporal-distance steps", "goal_noise": "x-y noise on curriculum goals",
    "eta_eps": "uncertainty eps in 1/(mu + eps)", "beta": "alpha offset beta (Eq. 6)",
    "kappa": "alpha slope kappa (Eq. 6)", "kde_bandwidth": "KDE bandwidth (z-normalised)",
    "kde_samples": "achieved samples (and final-goal examples) in the KDE",
    "kde_repeats": "Eq. 6's KL: mean of this many estimates, each from its own draws",
    "reachable_only": "1: drop start-unreachable landmarks from Eq. 5's top-k (ours); 0: as Eq. 5",
    "early_resample": "1: resample unused VQ codes from data after the first iteration (ours); 0: first at the first rebuild",
    "vq_resample_every": "> 0: every iteration's VQ updates also resample the codes unused over every N of them (ours, session 43); 0: off",
    "vq_data_init": "1: the codebook starts as encoder outputs of the first iteration's data (ours); 0: N(0, 1)",
    "recent_counts": "1: Eq. 5's counts are the codes of the VQ buffer's observations (ours); 0: the visits since the last rebuild (0 at every goal choice with graph_every 1)",
    "start_landmark": "1: plan and take Eq. 5's geodesics from psi(phi(o_0)) (the paper); 0: from o_0 (ours before)",
    "stored_landmarks": "1: state envs' landmarks are a stored recent observation per code, as for images (ours; ant presets); 0: decoded codes (the paper)",
    "agent_reach_terminal": "1: the agent critic's TD target is 0 where a transition reaches its goal (ours, session 24); 0: y = r + gamma Q' everywhere (the paper)",
    "alpha_per_goal": "1: n-way mazes' Eq. 6 KL is the largest of one KL per final goal, so alpha waits until every goal is covered (ours, session 26); 0: one KL over all goals (the paper)",
    "norm_from_rollouts": "1: the agent's observation normaliser counts each collected observation once (ours, default); 0: every update batch's obs (before session 11)",
    "curriculum": "0/false: final goal only (ablation; traced, --sweep curriculum=0,1 works)",
    "use_graph": "0/false: direct temporal distance, no geodesic (ablation; traced)",
    "planning": "0/false: no waypoints (ablation; traced)",
    "goal_convergence": "0/false: alpha = 0 (ablation; traced)",
    "landmarks": "codes (decoded VQ codes) or replay (quantised replay observations; ablation)",
    "replay_candidates": "candidates for landmarks=replay", "seed": "root PRNG seed",
    "seeds": "independent seeds per sweep point (vmapped)",
    "checkpoint_every": "checkpoint every N chunks (and on Ctrl-C)",
    "plot_every": "redraw plots every N chunks",
}


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="python -m cqm_jax.train", description=__doc__,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter, allow_abbrev=False)
    ap.add_argument("--preset", default="default",
                    help=f"a configs/*.yaml name or a YAML path; presets: {config_lib.preset_names()}")
    ap.add_argument("--run-dir", default=None, help="output directory (default runs/<env>-<time>)")
    ap.add_argument("--resume", default=None, metavar="RUN_DIR",
                    help="continue the run in RUN_DIR from its last checkpoint (its config.json "
                         "fixes the config; only --env-steps may be given, to extend the run)")
    ap.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                    help=f"vmap a traced hyperparameter over values; one of {list(TRACED)}")
    ap.add_argument("--ablations", action="store_true",
                    help="members: the full method and each ablation of paper Fig. 9 "
                         f"({', '.join(ABLATIONS)}), each x --seeds (and x --sweep), "
                         "in one compiled program; labels like no_graph/seed0")
    ap.add_argument("--no-progress", action="store_true", help="plain log lines, no progress bar")
    ap.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                    help="wall-time budget, compile included: stop (with a checkpoint) before "
                         "a chunk that would end past it at the last chunk's pace")
    ap.add_argument("--compile-cache", default=None, metavar="DIR|off",
                    help="JAX persistent compilation cache: a second run of the same program "
                         "loads it instead of compiling (default $CQM_COMPILE_CACHE or "
                         "~/.cache/cqm_jax/xla; off: none)")
    for f in dataclasses.fields(Config):
        flag = "--" + f.name.replace("_", "-")
        ap.add_argument(flag, dest=f.name, default=None,
                        help=f"{FIELD_HELP.get(f.name, f.name)} (preset value; base {f.default!r})")
    return ap


# ``--ablations``: member groups (label prefix: the switch turned off), the full method first.
_ABLATED = {"no_curriculum": "curriculum", "no_graph": "use_graph", "no_planning": "planning",
            "no_goal_convergence": "goal_convergence"}
ABLATIONS = {"full": {f: 1.0 for f in SWITCHES},
             **{name: {f: float(f != off) for f in SWITCHES} for name, off in _ABLATED.items()}}


def parse_sweeps(items: list[str]) -> dict[str, list[float]]:
    sweeps = {}
    for item in items:
        name, _, values = item.partition("=")
        name = name.strip().replace("-", "_")
        if name not in TRACED:
            raise ValueError(f"--sweep: {name!r} is not a traced hyperparameter; one of {list(TRACED)}")
        read = ((lambda v: config_lib.coerce_field(name, v)) if name in SWITCHES
                else float)  # switches also read true/false
        try:
            vals = [read(v) for v in values.split(",") if v.strip()]
        except ValueError:
            what = "0/1 or true/false" if name in SWITCHES else "numbers"
            raise ValueError(f"--sweep {name}: values must be {what}, got {values!r}") from None
        if not vals:
            raise ValueError(f"--sweep {name}: no values given")
        sweeps[name] = vals
    return sweeps


def member_points(cfg: Config, sweeps: dict[str, list[float]], ablations: bool = False):
    """[(label prefix, overrides of traced fields)] for every ablation group x sweep point:
    ``("no_graph/critic_lr=0.001", {...})``; the prefix is "" with neither. Each point's config
    is validated like a flag."""
    if ablations:
        clash = sorted(set(sweeps) & set(SWITCHES))
        if clash:
            raise ValueError(f"--ablations sets {list(SWITCHES)} itself; do not also sweep {clash}")
        for f in SWITCHES:
            if getattr(cfg, f) != 1:
                raise ValueError(f"{f}: --ablations needs the full method as the base "
                                 f"(leave {f} at 1), got {getattr(cfg, f)!r}")
    groups = list(ABLATIONS.items()) if ablations else [("", {})]
    names = list(sweeps)
    points = []
    for group, switches in groups:
        for values in itertools.product(*[sweeps[n] for n in names]):
            over = {**switches, **dict(zip(names, values))}
            config_lib.validate(cfg.replace(**over))  # each sweep value is checked like a flag
            if (config_lib.is_image_env(cfg.env) and cfg.goal_noise == 0
                    and over.get("goal_noise", 0) != 0):
                raise ValueError(f"goal_noise: image envs trace the noisy-goal renderer only "
                                 f"when the base goal_noise is > 0; set --goal-noise to one of "
                                 f"the swept values, got {cfg.goal_noise!r}")
            tag = "/".join(t for t in (group, ",".join(f"{n}={v:g}" for n, v in zip(names, values)))
                           if t)
            points.append((tag, over))
    return points


def members_of(cfg: Config, sweeps: dict[str, list[float]], ablations: bool = False):
    """(labels, stacked hparams) for every (ablation group x) sweep point x seed: labels
    ``seed0``, ``critic_lr=0.001/seed0``, ``full/seed0``, ``no_graph/critic_lr=0.001/seed0``."""
    labels, rows = [], []
    for tag, over in member_points(cfg, sweeps, ablations):
        hp = hparams_from_config(cfg.replace(**over))
        for s in range(cfg.seeds):
            labels.append(f"{tag}/seed{s}" if tag else f"seed{s}")
            rows.append(hp)
    hp = {k: jnp.stack([r[k] for r in rows]) for k in rows[0]}
    return labels, hp


# fields whose default changed after they were added, with the value a run directory whose
# config.json predates the field ran at (so it resumes and reopens as it ran)
_DEFAULT_BEFORE_FIELD = {"landmark_min_separation": 0.0}  # default -1 from session 50


def load_run_config(run_dir: str):
    """(config, sweeps, ablations) of a run directory's ``config.json`` (what ``run`` wrote).
    A key it lacks takes the current default, except those of ``_DEFAULT_BEFORE_FIELD``."""
    with open(os.path.join(run_dir, "config.json")) as f:
        saved = json.load(f)
    cfg = config_lib.from_dict({**_DEFAULT_BEFORE_FIELD, **saved["config"]})
    sweeps = {k: list(v) for k, v in saved["sweeps"].items()}
    return cfg, sweeps, bool(saved.get("ablations", False))


def open_run(run_dir: str):
    """(config, member labels, member hparams, env, trainer) of a run directory, built as
    ``run`` built them: what the scripts that read a finished run start from."""
    cfg, sweeps, ablations = load_run_config(run_dir)
    labels, hp = members_of(cfg, sweeps, ablations)
    env = make_env(cfg)  # image side and horizon overrides of the config
    return cfg, labels, hp, env, make_train(cfg, env, n_members=len(labels))


def restore_run_state(run_dir: str, trainer, step: int | None = None):
    """``(state, progress)`` of a run's checkpoint (default: the latest), restored only into
    the structure ``trainer.init`` makes (``checkpoint.restore`` refuses any other)."""
    return ckpt.restore(os.path.join(run_dir, "checkpoints"),
                        jax.eval_shape(trainer.init, jax.random.key(trainer.cfg.seed)), step=step)


# the parser's arguments besides the config fields that a resume cannot take
_RESUME_FIXED = ("preset", "sweep", "ablations", "run_dir")


def resume_config(args):
    """(config, sweeps, ablations) to resume ``args.resume`` with: the run's own, and a larger
    ``--env-steps`` if given (written back to its config.json, so a later resume keeps it).
    Any other config flag, ``--preset``, ``--sweep``, ``--ablations`` or ``--run-dir`` would be
    silently ignored, so it is refused (ValueError naming it), as is an ``--env-steps`` below
    what the run's last checkpoint already holds."""
    run_dir = args.resume
    if not os.path.exists(os.path.join(run_dir, "config.json")):
        raise ValueError(f"--resume: {run_dir!r} has no config.json (not a run directory)")
    cfg, sweeps, ablations = load_run_config(run_dir)
    given = [f"--{f.name.replace('_', '-')}" for f in dataclasses.fields(Config)
             if f.name != "env_steps" and getattr(args, f.name) is not None]
    ap = build_parser()
    given += [f"--{k.replace('_', '-')}" for k in _RESUME_FIXED
              if getattr(args, k) != ap.get_default(k)]
    if given:
        raise ValueError(f"--resume: the run's config.json fixes its config; only --env-steps "
                         f"may be given with --resume, got {', '.join(given)}")
    new = cfg if args.env_steps is None else config_lib.from_dict({"env_steps": args.env_steps}, cfg)
    if new.env_steps != cfg.env_steps:
        horizon = make_env(new).horizon
        config_lib.validate(new, horizon)
        step = ckpt.latest_step(os.path.join(run_dir, "checkpoints")) or 0
        sizes = config_lib.derived(new, horizon)
        done = step * new.iters_per_chunk * sizes["steps_per_iter"]
        if new.env_steps < done:
            raise ValueError(f"env_steps: the run's last checkpoint already holds {done:,} env "
                             f"steps per member (chunk {step}); --env-steps must be at least "
                             f"that, got {new.env_steps!r}")
        path = os.path.join(run_dir, "config.json")
        with open(path) as f:
            saved = json.load(f)
        saved["config"]["env_steps"] = new.env_steps
        ckpt.write_json_atomic(path, saved)
        print(f"[cqm] resume: env_steps {cfg.env_steps:,} -> {new.env_steps:,} per member "
              f"(config.json updated)", flush=True)
        cfg = new
    return cfg, sweeps, ablations


def resolve_config(args) -> Config:
    cfg = config_lib.load_preset(args.preset)
    overrides = {f.name: getattr(args, f.name) for f in dataclasses.fields(Config)
                 if getattr(args, f.name) is not None}
    return config_lib.from_dict(overrides, cfg)


class _Interrupt:
    """First Ctrl-C: finish the chunk, checkpoint, stop. Second: stop at once."""

    def __init__(self):
        self.flag = False
        self._prev = signal.signal(signal.SIGINT, self._handle)

    def _handle(self, *_):
        if self.flag:
            signal.signal(signal.SIGINT, self._prev)
            raise KeyboardInterrupt
        self.flag = True
        print("\n[cqm] interrupt: finishing this chunk, then checkpointing", flush=True)

    def restore(self):
        signal.signal(signal.SIGINT, self._prev)


def _rows_of(metrics: dict, labels: list[str]) -> list[dict]:
    """Chunk metrics (iters, members) -> one row per iteration with a list per member."""
    env_steps = np.asarray(metrics.pop("env_steps"))
    arrs = {k: np.asarray(v, dtype=np.float64) for k, v in metrics.items()}
    rows = []
    for i in range(env_steps.shape[0]):
        row = {"env_steps": int(env_steps[i])}
        row.update({k: [float(x) for x in v[i]] for k, v in arrs.items()})
        rows.append(row)
    return rows


def next_chunk_overruns(elapsed_s: float, last_chunk_s: float, time_limit: float | None) -> bool:
    """Whether a run with ``time_limit`` seconds (None: no limit) stops before its next chunk:
    after ``elapsed_s`` seconds, a chunk as long as the last one (``last_chunk_s``) would end
    past the limit. So a run ends within the limit (plus the final plots and checkpoint) unless
    compilation and the first chunk alone exceed it: a device call capped at 10 minutes can
    pass its remaining time."""
    return time_limit is not None and elapsed_s + last_chunk_s > time_limit


def steps_to_success(rows: list[dict], n_members: int, level: float = 0.9,
                     eval_at_start: bool = True) -> dict:
    """The env steps of training after which each member's ``success_any`` reached ``level``,
    and after which the member mean did (None where never), from the metric rows of a whole run
    (one row per iteration, from the first).

    A row's evaluation ran at the start of its iteration (``Trainer.iteration``), so it measures
    the agent trained on the env steps of the rows before it: the count reported is the
    previous row's ``env_steps`` (0 for the first row), not the row's own, which is one
    iteration more. ``eval_at_start=False`` is for runs before 2026-12-13 (their
    ``config.json`` has no ``eval_at``), which evaluated after the iteration's updates: there
    the row's own ``env_steps`` is the count. Both give the same count for the same agent.

    Rows that carry ``wall_s`` (``run`` adds it, for the rows of its own process, to the rows
    it hands here; metrics.jsonl does not keep it) also give ``wall_s_to_success_{level}`` and
    ``wall_s_to_mean_success_{level}``: the ``wall_s`` of the row whose evaluation crossed,
    i.e. seconds since ``run`` began (build and compile included) when the run had that
    evaluation, an upper bound on when that agent existed; None for rows without it (before
    a resume).

    One evaluation can cross by luck: all its episodes start alike, so a policy that happens to
    run through the goal (even an untrained one) scores near 1 once and 0 next time.
    ``env_steps_to_held_success_{level}`` and ``env_steps_to_held_mean_success_{level}`` count
    only a crossing whose next evaluation is at ``level`` too (two in a row; None where the run
    ends before one), the same env-step convention.
    """
    per, per_wall = [None] * n_members, [None] * n_members
    held = [None] * n_members
    mean = mean_wall = held_mean = None
    trained_on = 0  # env steps collected before the row's iteration
    prev = None  # (steps, vals, their mean) of the previous row with an evaluation
    for r in rows:
        vals = r.get("success_any")
        steps = trained_on if eval_at_start else int(r["env_steps"])
        if vals is not None:
            avg = sum(vals) / len(vals)
            for i, v in enumerate(vals):
                if per[i] is None and v >= level:
                    per[i], per_wall[i] = steps, r.get("wall_s")
                if held[i] is None and prev is not None and v >= level and prev[1][i] >= level:
                    held[i] = prev[0]
            if mean is None and avg >= level:
                mean, mean_wall = steps, r.get("wall_s")
            if held_mean is None and prev is not None and avg >= level and prev[2] >= level:
                held_mean = prev[0]
            prev = (steps, vals, avg)
        trained_on = int(r["env_steps"])
    out = {f"env_steps_to_success_{level}": per, f"env_steps_to_mean_success_{level}": mean,
           f"env_steps_to_held_success_{level}": held,
           f"env_steps_to_held_mean_success_{level}": held_mean}
    if any("wall_s" in r for r in rows):
        out[f"wall_s_to_success_{level}"] = per_wall
        out[f"wall_s_to_mean_success_{level}"] = mean_wall
    return out


def make_env(cfg: Config, **overrides):
    """The config's env: image side for -Viz envs, and the horizon override if set;
    ``overrides`` go to the env's constructor on top (e.g. a probe's camera settings)."""
    kw = {}
    if config_lib.is_image_env(cfg.env):
        kw["image_size"] = cfg.image_size
        kw["goal_heading"] = cfg.goal_heading
    if cfg.env in config_lib.EGO_CAMERA_ENVS:
        kw.update({k: getattr(cfg, f) for f, k in config_lib.EGO_CAMERA_FIELDS.items()})
    if cfg.horizon:
        kw["horizon"] = cfg.horizon
    return envs_mjx.make(cfg.env, **{**kw, **overrides})


def state_bytes(abstract_state) -> dict:
    """Device bytes of a RunState per member: the whole member state and its RL buffer."""
    def total(tree):
        return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)
                   if not jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key))
    m = abstract_state.members
    n = jax.tree.leaves(m)[0].shape[0]
    return {"member": total(m) // n, "rl_buffer": total(m.buffer) // n}


def run(cfg: Config, run_dir: str, sweeps: dict, resume: bool = False, progress_bar: bool = True,
        max_chunks: int | None = None, time_limit: float | None = None,
        ablations: bool = False) -> dict:
    """Train; returns a summary dict. ``max_chunks`` (tests) or ``time_limit`` (seconds of wall
    time, compile included: no chunk starts that would end past it at the last chunk's pace,
    ``next_chunk_overruns``) stop early, with a checkpoint; ``--resume`` continues.
    ``ablations``: the full method and each ablation as member groups (``members_of``)."""
    from cqm_jax import plots
    if time_limit is not None and (isinstance(time_limit, bool)
                                   or not isinstance(time_limit, numbers.Real)
                                   or not time_limit > 0):
        raise ValueError(f"time_limit: must be a positive number of seconds, got {time_limit!r}")
    env = make_env(cfg)
    config_lib.validate(cfg, env.horizon)
    labels, hp = members_of(cfg, sweeps, ablations)
    trainer = make_train(cfg, env, n_members=len(labels))
    sizes = trainer.sizes
    nbytes = state_bytes(jax.eval_shape(trainer.init, jax.random.key(cfg.seed)))
    print(f"[cqm] device state per member: {nbytes['member']:,} B = "
          f"{nbytes['member'] / 2**30:.2f} GiB (RL buffer {nbytes['rl_buffer']:,} B); "
          f"{len(labels)} member(s): "
          f"{len(labels) * nbytes['member'] / 2**30:.2f} GiB", flush=True)
    os.makedirs(run_dir, exist_ok=True)
    ckpt_dir = os.path.join(run_dir, "checkpoints")
    metrics_path = os.path.join(run_dir, "metrics.jsonl")
    key = jax.random.key(cfg.seed)

    t0 = time.perf_counter()
    init_fn, chunk_fn, hp, state_sh, mesh = sharding.shard_train(trainer, key, hp)
    if resume:
        abstract = jax.eval_shape(trainer.init, key)
        state, prog = ckpt.restore(ckpt_dir, abstract, shardings=state_sh)
        start = int(prog["chunk"])
        rows_done = int(prog["rows"])
        with open(metrics_path) if os.path.exists(metrics_path) else open(os.devnull) as f:
            kept = [line for _, line in zip(range(rows_done), f)]
        with open(metrics_path, "w") as f:
            f.writelines(kept)
        rows_all = [json.loads(line) for line in kept]
    else:
        # placed like a restored state (shard_train's init_fn), so both lower to the same
        # program (no recompile on resume, and a persistent compilation cache serves either)
        state = init_fn(key, hp)
        start, rows_all = 0, []
        open(metrics_path, "w").close()
        ckpt.write_json_atomic(os.path.join(run_dir, "config.json"),
                               {"config": dataclasses.asdict(cfg), "sweeps": sweeps,
                                "ablations": ablations, "members": labels,
                                # a row's evaluation ran before its iteration's env steps (older
                                # runs lack this key: they evaluated after the updates)
                                "eval_at": "iteration_start"})
    compiled = chunk_fn.lower(state, hp).compile()
    compile_s = time.perf_counter() - t0
    print(f"[cqm] {cfg.env}: {len(labels)} member(s), {sizes['n_chunks']} chunks of "
          f"{cfg.iters_per_chunk} iterations x {sizes['steps_per_iter']} env steps; "
          f"{sizes['updates_per_iter']} updates/iter; {mesh.devices.size} device(s); "
          f"compile {compile_s:.1f}s", flush=True)

    writer = None
    try:
        from tensorboardX import SummaryWriter
        writer = SummaryWriter(os.path.join(run_dir, "tb"))
    except ImportError:
        pass
    bar = None
    total = sizes["n_chunks"] * cfg.iters_per_chunk * sizes["steps_per_iter"]
    if progress_bar:
        from tqdm import tqdm
        bar = tqdm(total=total, initial=start * cfg.iters_per_chunk * sizes["steps_per_iter"],
                   unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stdout)
    interrupt = _Interrupt()
    run_s, chunk = 0.0, start - 1  # chunk: the last one done (none yet)
    pass_s, stopped_by_limit = 0.0, False  # a whole loop pass's seconds; the limit's stop
    # env_steps -> seconds since run() began, for this process's rows; kept out of
    # metrics.jsonl so that the metrics of a run and of its exact resume stay equal
    wall = {}
    last_chunk = sizes["n_chunks"] if max_chunks is None else min(sizes["n_chunks"], start + max_chunks)
    try:
        for chunk in range(start, last_chunk):
            t = time.perf_counter()
            state, met = compiled(state, hp)
            met = jax.device_get(met)
            dt = time.perf_counter() - t
            run_s += dt
            rows = _rows_of(dict(met), labels)
            for k, r in enumerate(rows):  # seconds since run() began, interpolated in the chunk
                wall[r["env_steps"]] = round(t - t0 + dt * (k + 1) / len(rows), 2)
            rows_all += rows
            with open(metrics_path, "a") as f:
                for r in rows:
                    f.write(json.dumps(r) + "\n")
            last = rows[-1]
            sps = cfg.iters_per_chunk * sizes["steps_per_iter"] * len(labels) / dt
            if writer is not None:
                for r in rows:
                    for k, v in r.items():
                        if k != "env_steps" and np.all(np.isfinite(v)):
                            writer.add_scalar(k, float(np.mean(v)), r["env_steps"])
            post = dict(sps=f"{sps:,.0f}", success=f"{np.mean(last['success_any']):.2f}",
                        alpha=f"{np.mean(last['alpha']):.2f}",
                        nodes=f"{np.mean(last['graph_nodes']):.0f}")
            if bar is not None:
                bar.set_postfix(post, refresh=False)
                bar.update(cfg.iters_per_chunk * sizes["steps_per_iter"])
            else:
                print(f"[cqm] chunk {chunk + 1}/{sizes['n_chunks']} steps {last['env_steps']:,} "
                      + " ".join(f"{k}={v}" for k, v in post.items()), flush=True)
            # the pace: the last chunk, or the whole previous pass with its plots and checkpoint
            out_of_time = chunk + 1 < last_chunk and next_chunk_overruns(
                time.perf_counter() - t0, max(dt, pass_s), time_limit)
            done = chunk + 1 == last_chunk or out_of_time
            if (chunk + 1) % cfg.plot_every == 0 or done or interrupt.flag:
                _draw(plots, trainer, state, hp, rows_all, labels, run_dir)
            if (chunk + 1) % cfg.checkpoint_every == 0 or done or interrupt.flag:
                ckpt.save(ckpt_dir, chunk + 1, state, {"chunk": chunk + 1, "rows": len(rows_all)})
            pass_s = time.perf_counter() - t
            if out_of_time:
                stopped_by_limit = True
                print(f"[cqm] time limit: chunk {chunk + 2} would end past {time_limit:g} s; "
                      f"stopped after chunk {chunk + 1}", flush=True)
                break
            if interrupt.flag:
                print(f"[cqm] checkpoint written at chunk {chunk + 1}; resume with "
                      f"--resume {run_dir}", flush=True)
                break
    finally:
        interrupt.restore()
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
    final = rows_all[-1] if rows_all else {}
    summary = {"compile_s": compile_s, "run_s": run_s, "chunks_done": chunk + 1 - start,
               "env_steps": final.get("env_steps", 0), "members": labels,
               "success_any": final.get("success_any"), "interrupted": interrupt.flag,
               "stopped_by_time_limit": stopped_by_limit,
               **steps_to_success([dict(r, wall_s=wall[r["env_steps"]]) if r["env_steps"] in wall
                                   else r for r in rows_all], len(labels))}
    ckpt.write_json_atomic(os.path.join(run_dir, "summary.json"), summary)
    print(f"[cqm] done: compile {compile_s:.1f}s, run {run_s:.1f}s; final success "
          f"{final.get('success_any')}; outputs in {run_dir}", flush=True)
    if "wall_s_to_success_0.9" in summary:
        print(f"[cqm] success >= 0.9 first evaluated at (s since start, per member) "
              f"{summary['wall_s_to_success_0.9']}, the mean at "
              f"{summary['wall_s_to_mean_success_0.9']}", flush=True)
    print(f"[cqm] env steps to success >= 0.9 per member {summary['env_steps_to_success_0.9']}; "
          f"held (two evaluations in a row) {summary['env_steps_to_held_success_0.9']}, the mean "
          f"{summary['env_steps_to_held_mean_success_0.9']}", flush=True)
    return summary


def _draw(plots, trainer, state, hp, rows, labels, run_dir):
    plots.plot_curves(rows, labels, os.path.join(run_dir, "curves.png"))
    m0 = jax.tree.map(lambda x: x[0], state.members)
    hp0 = jax.tree.map(lambda x: x[0], hp)
    m = jax.device_get(m0)
    env = trainer.env
    title = f"{env.name} {labels[0]} at {rows[-1]['env_steps']:,} env steps"
    # image envs: landmarks drawn at the states their stored images show
    nodes = (m.images.landmarks.state[np.maximum(m.graph.node_code, 0)] if trainer.image
             else m.graph.nodes)
    plots.plot_graph(env.spec, env.xy(nodes), m.graph.node_mask, m.graph.edge_dist,
                     env.xy(m.last_goals), m.last_is_final, env.xy(env.final_goals),
                     os.path.join(run_dir, "graph.png"), title=title)
    if trainer.image:
        if "example_plan" not in _JIT_CACHE or _JIT_CACHE["example_plan"][0] is not trainer:
            _JIT_CACHE["example_plan"] = (trainer, jax.jit(trainer.example_plan))
        key = jax.random.fold_in(jax.random.key(trainer.cfg.seed), rows[-1]["env_steps"])
        with trainer.precision():  # the plan as the trainer's own matmuls would make it
            start, wps, count, wp_states = jax.device_get(
                _JIT_CACHE["example_plan"][1](m0, key, hp0))
        plots.plot_curriculum_images(
            m.images.last_goal_images, m.last_is_final, start, wps[:int(count)],
            env.xy(wp_states[:int(count)]), os.path.join(run_dir, "curriculum_goals.png"),
            title=title)


_JIT_CACHE: dict = {}  # the jitted example_plan of the current trainer (plots)


def use_compile_cache(path: str | None) -> str | None:
    """Point JAX's persistent compilation cache at ``path`` (None: $CQM_COMPILE_CACHE or
    ~/.cache/cqm_jax/xla; "off": no cache); returns the directory in use, or None.

    A cache JAX was already given (``jax_compilation_cache_dir`` set by the caller, e.g. a
    notebook or the tests) is kept. A given directory that cannot be created is an error
    (``OSError``); the default one only turns the cache off, with a message.
    """
    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    given = path is not None
    path = path if given else os.environ.get(
        "CQM_COMPILE_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "cqm_jax", "xla"))
    if path.lower() == "off":
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        if given:
            raise OSError(f"--compile-cache: cannot create {path!r}: {e}") from e
        print(f"[cqm] no compilation cache ({path!r}: {e})", file=sys.stderr)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    return path


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cache = use_compile_cache(args.compile_cache)
        if cache:
            print(f"[cqm] compilation cache: {cache} (--compile-cache off: none)", flush=True)
        if args.resume:
            cfg, sweeps, ablations = resume_config(args)
            run_dir = args.resume
        else:
            cfg = resolve_config(args)
            sweeps = parse_sweeps(args.sweep)
            ablations = args.ablations
            if cfg.env not in envs_mjx.list_envs():
                raise ValueError(f"env: unknown name {cfg.env!r}; known envs: {envs_mjx.list_envs()}")
            run_dir = args.run_dir or os.path.join("runs", f"{cfg.env}-{time.strftime('%Y%m%d-%H%M%S')}")
            held = [n for n in ("config.json", "metrics.jsonl", "checkpoints")
                    if os.path.exists(os.path.join(run_dir, n))]
            if held:  # a new run would overwrite its metrics and checkpoints
                raise ValueError(f"--run-dir: {run_dir!r} already holds a run ({', '.join(held)}); "
                                 f"continue it with --resume {run_dir} (and --env-steps to extend "
                                 f"it), or choose another directory")
        config_lib.validate(cfg, make_env(cfg).horizon)
        member_points(cfg, sweeps, ablations)  # --ablations / --sweep clashes, before building
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        summary = run(cfg, run_dir, sweeps, resume=bool(args.resume),
                      progress_bar=not args.no_progress, time_limit=args.time_limit,
                      ablations=ablations)
    except ckpt.CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 130 if summary["interrupted"] else 0


if __name__ == "__main__":
    sys.exit(main())
