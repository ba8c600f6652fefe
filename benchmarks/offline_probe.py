"""Offline probe: can the agent learn to reach goals, and its graph critic temporal distances,
from a fixed set of random-action episodes? Curriculum, graph and VQ-VAE left out.

Why (issue #8): the PointNMaze-Viz runs never reached the final goal, and on a small CPU copy
the learnt policy moved no farther than random actions (session 40). This asks whether the image agent's own learning
(encoders trained by the TD losses) is the bottleneck, apart from exploration: the same data,
the same number of updates, a state agent and an image agent side by side.

One run of this script, for one config (the train CLI's flags; ``--preset`` and overrides):
1. ``--episodes`` random-action episodes (``num_envs`` at a time; the trainer's random phase)
   into the replay buffer;
2. ``--updates`` agent updates (agent critic, actor, graph critic: HER ratios 0.8 / 1.0, the
   trainer's ``update_steps``), and every ``--eval-every`` updates:
   - **reach**: the deterministic policy from fresh resets towards goals that the random
     episodes visited (states at random steps of stored episodes: their images for image
     envs), ``--eval-goals`` of them; success (the env's test at the last step, and at any
     step) binned by the goal's x-y distance from the start;
   - **distance**: the graph critic's TemporalDist(o_t -> o_{t+k}) over stored episode pairs
     k steps apart (median per k) and its Spearman rank correlation with k;
3. prints a table and writes ``--out`` (JSON: config, per-evaluation rows).

    python benchmarks/offline_probe.py --preset default --out /tmp/probe_state.json
    python benchmarks/offline_probe.py --preset PointNMaze-Viz --image-size 32 \
        --hidden 128,128 --batch-size 128 --encoder-filters 16 --encoder-strides 2,2,2 \
        --out /tmp/probe_viz.json

The probe's own flags: --episodes, --updates, --eval-every, --eval-goals, --chunk, --out,
--probe-seed, --camera, --env-kw. Everything else goes to the train CLI's parser (``python -m cqm_jax.train -h``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from cqm_jax import config as config_lib  # noqa: E402
from cqm_jax import train as train_lib  # noqa: E402
from cqm_jax.baseline import is_image_env  # noqa: E402
from cqm_jax.trainer import hparams_from_config, make_train  # noqa: E402

GAPS = (1, 2, 4, 8, 16, 32, 64, 128)  # those up to the horizon
ENV_KW = ("fov_deg", "tilt_deg", "camera_height")
BINS = ((0.0, 1.0), (1.0, 2.0), (2.0, 3.0), (3.0, 4.0), (4.0, 6.0), (6.0, 100.0))


def parse(argv):
    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--episodes", type=int, default=320)
    own.add_argument("--updates", type=int, default=20000)
    own.add_argument("--eval-every", type=int, default=5000)
    own.add_argument("--eval-goals", type=int, default=256)
    own.add_argument("--chunk", type=int, default=500)
    own.add_argument("--probe-seed", type=int, default=0)
    own.add_argument("--out", default=None)
    own.add_argument("--camera", choices=("preset", "topdown"), default="preset",
                     help="image envs: 'topdown' swaps the preset's camera for a top-down one "
                          "(point drawn as PointSpiralMaze-Viz draws it: sphere 1.0, arrow 2), "
                          "to tell the view's information from the agent's learning")
    own.add_argument("--env-kw", action="append", default=[], metavar="NAME=NUMBER",
                     help="image envs: a camera setting of envs_mjx.vision.VisionPointMazeEnv "
                          "(fov_deg, tilt_deg, camera_height), repeatable")
    args, rest = own.parse_known_args(argv)
    for name in ("episodes", "updates", "eval_every", "eval_goals", "chunk"):
        if getattr(args, name) <= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0, got {getattr(args, name)}")
    if args.updates % args.chunk or args.eval_every % args.chunk:
        raise ValueError(f"--updates ({args.updates}) and --eval-every ({args.eval_every}) "
                         f"must be multiples of --chunk ({args.chunk})")
    env_kw = {}
    for item in args.env_kw:
        name, _, value = item.partition("=")
        if name not in ENV_KW:
            raise ValueError(f"--env-kw: name must be one of {ENV_KW}, got {item!r}")
        try:
            env_kw[name] = float(value)
        except ValueError:
            raise ValueError(f"--env-kw: {name} needs a number, got {item!r}") from None
    args.env_kw = env_kw
    targs = train_lib.build_parser().parse_args(rest)
    return args, train_lib.resolve_config(targs)


def _fmt(x):
    return "-" if x is None else f"{x:.2f}"


def spearman(a, b):
    """Spearman's rho with tied values given their average rank (the gaps repeat 64 times
    each); sessions before 42 ranked ties in arbitrary order, which read rho low."""
    return float(scipy.stats.spearmanr(a, b).statistic)


def main(argv=None):
    args, cfg = parse(sys.argv[1:] if argv is None else argv)
    kw = dict(args.env_kw)
    if args.camera == "topdown":
        kw.update(camera="topdown", sphere_radius=1.0, arrow_scale=2.0)
    if kw and not config_lib.is_image_env(cfg.env):
        raise ValueError(f"--camera / --env-kw: {cfg.env!r} is not an image env")
    env = train_lib.make_env(cfg, **kw)
    trainer = make_train(cfg, env, n_members=1)
    base, agent, buffer = trainer.baseline, trainer.agent, trainer.buffer
    image = is_image_env(env)
    hp = hparams_from_config(cfg)
    n_env, h = cfg.num_envs, env.horizon
    n_rounds = -(-args.episodes // n_env)
    if n_rounds * n_env > buffer.n_episodes:
        raise ValueError(f"--episodes {args.episodes}: the buffer holds {buffer.n_episodes} "
                         f"episodes (--buffer-size {cfg.buffer_size})")
    key = jax.random.PRNGKey(args.probe_seed)
    k_agent, k_data, k_train, k_eval = jax.random.split(key, 4)
    agent_state, buf = agent.init(k_agent), buffer.init()

    @jax.jit
    def collect(agent_state, buf, k):
        ro = base.rollout(agent_state, k, hp, random_actions=True)
        return agent.observe(agent_state, ro.obs, hp), base.store(buf, ro)

    t0 = time.time()
    for i in range(n_rounds):
        agent_state, buf = collect(agent_state, buf, jax.random.fold_in(k_data, i))
    jax.block_until_ready(buf)
    print(f"[probe] {n_rounds * n_env} random episodes ({n_rounds * n_env * h:,} env steps) "
          f"in {time.time() - t0:.1f} s", flush=True)
    states_all = buf.states if image else buf.obs  # (n, H+1, s)
    n_ep = int(buf.size)

    @jax.jit
    def train_chunk(agent_state, k, first):
        return base.update_steps(agent_state, buf, k, hp, args.chunk, cfg.batch_size,
                                 first_step=first)

    # evaluation goals: states at uniform steps 1..H of uniform stored episodes
    rng = np.random.default_rng(args.probe_seed)
    ge = rng.integers(0, n_ep, args.eval_goals)
    gt = rng.integers(1, h + 1, args.eval_goals)
    goal_states = jnp.asarray(np.asarray(states_all)[ge, gt])

    @jax.jit
    def reach(agent_state, k):
        ro = base.rollout(agent_state, k, hp, random_actions=False, explore=False,
                          reset_goals=goal_states)
        obs, goal = ro.test_obs(), ro.test_goal()
        start_d = jnp.linalg.norm(env.xy(obs[:, 0]) - env.xy(goal), axis=-1)
        final_d = jnp.linalg.norm(env.xy(obs[:, -1]) - env.xy(goal), axis=-1)
        return ro.reached[:, -1], jnp.any(ro.reached, 1), start_d, final_d

    # distance pairs: 64 per gap from uniform stored episodes
    n_pairs = 64
    gap_list = [g for g in GAPS if g <= h]
    pe = rng.integers(0, n_ep, (len(gap_list), n_pairs))
    pt = np.stack([rng.integers(0, h + 1 - g, n_pairs) for g in gap_list])
    gaps = np.broadcast_to(np.asarray(gap_list)[:, None], pt.shape)
    obs_np = buf.obs
    o_i = obs_np[pe, pt]
    o_j = obs_np[pe, pt + gaps]
    xy = np.asarray(env.xy(states_all))
    xy_d = np.linalg.norm(xy[pe, pt] - xy[pe, pt + gaps], axis=-1)

    @jax.jit
    def distances(agent_state):
        return agent.temporal_distance(agent_state, o_i, o_j)

    rows = []

    def evaluate(n_upd, metrics, train_s):
        succ, succ_any, sd, fd = (np.asarray(x) for x in reach(agent_state,
                                                               jax.random.fold_in(k_eval, n_upd)))
        d = np.asarray(distances(agent_state))
        row = {"updates": n_upd, "train_s": round(train_s, 1),
               "success": float(succ.mean()), "success_any": float(succ_any.mean()),
               "final_distance": float(fd.mean()), "start_distance": float(sd.mean()),
               "bins": [], "median_td_by_gap": {str(g): float(np.median(d[i]))
                                                for i, g in enumerate(gap_list)},
               "spearman_td_gap": spearman(d.ravel(), gaps.ravel()),
               "spearman_td_xy": spearman(d.ravel(), xy_d.ravel()),
               **{k: float(v) for k, v in (metrics or {}).items()}}
        for lo, hi in BINS:
            m = (sd >= lo) & (sd < hi)
            row["bins"].append({"lo": lo, "hi": hi, "n": int(m.sum()),
                                "success": float(succ[m].mean()) if m.any() else None,
                                "success_any": float(succ_any[m].mean()) if m.any() else None})
        rows.append(row)
        b = " ".join(f"{r['lo']:g}-{r['hi']:g}:{_fmt(r['success'])}({r['n']})"
                     for r in row["bins"])
        td = " ".join(f"{g}:{row['median_td_by_gap'][str(g)]:.1f}" for g in gap_list)
        print(f"[probe] updates {n_upd:>6} ({train_s:6.0f} s) success {row['success']:.2f} "
              f"any {row['success_any']:.2f} final_d {row['final_distance']:.2f} | by start-goal "
              f"distance {b} | median TD by gap {td} | rho(gap) {row['spearman_td_gap']:.2f} "
              f"rho(xy) {row['spearman_td_xy']:.2f}", flush=True)

    evaluate(0, None, 0.0)
    t_train, done = 0.0, 0
    while done < args.updates:
        t0 = time.time()
        agent_state, met = train_chunk(agent_state, jax.random.fold_in(k_train, done),
                                       jnp.int32(done))
        jax.block_until_ready(agent_state)
        t_train += time.time() - t0
        done += args.chunk
        if done % args.eval_every == 0:
            evaluate(done, {k: met[k] for k in ("critic_loss", "graph_critic_loss", "q_mean") if k in met},
                     t_train)
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"config": {k: (list(v) if isinstance(v, tuple) else v)
                                  for k, v in vars(cfg).items()},
                       "probe": vars(args), "image": image, "episodes": n_ep,
                       "camera": str(getattr(env, "camera", None)),
                       "rows": rows}, f, indent=1, default=str)
    return rows


if __name__ == "__main__":
    main()
