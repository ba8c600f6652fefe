"""Does alpha (Eq. 6) read "the agent covers the final goal"? KL and alpha against coverage.

    python benchmarks/kde_calibration.py --env PointNMaze --out benchmarks/results/kde_calibration_pointn.json
    python benchmarks/kde_calibration.py --env PointNMaze --heading 3.1 --out ...
    python benchmarks/kde_calibration.py --env Point3WayMaze --cells 31,27,24,23 --bandwidths 0.2

Synthetic achieved sets (no learning involved): episodes of small random actions started in the
first c free cells along the maze's route from the start to the goal, for several c, so that the
goal cell is covered, nearly reached, or far. For each, the KL of Eq. 6 and alpha with the
env's beta/kappa (default the Point envs' -20/1), for

- ``single``: the final goal as one observation (heading and velocities 0);
- ``rest``: ``final_goal_samples`` without ``like`` (the env's agent at rest in the success disc);
- ``like``: ``final_goal_samples(like=other achieved observations)`` (the trainer's choice);
- ``like_maxgoal`` (n-way mazes only; the trainer's ``alpha_per_goal 1``): the ``like``
  examples split by the final goal they were placed at, one KL per goal against the same
  achieved set (``curriculum.kde_kl_by_goal``, as the trainer), the largest kept, so that
  alpha waits until every goal is covered,

each in the full observation space and on x-y alone, at several bandwidths. CPU is enough
(2000 x 2000 kernels). The calibration wanted: alpha 1 when the agent's states cover the goal
cell, small when they stop a cell short, ~0 when half the maze is unexplored.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402


def route_cells(spec):
    """Free cell centres in breadth-first order from the start (a route ends at the goal)."""
    free = spec.free
    order, seen, queue = [], {spec.start_cell}, collections.deque([spec.start_cell])
    while queue:
        c = queue.popleft()
        order.append(c)
        for d in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            n = (c[0] + d[0], c[1] + d[1])
            if 0 <= n[0] < free.shape[0] and 0 <= n[1] < free.shape[1] and free[n] and n not in seen:
                seen.add(n)
                queue.append(n)
    return np.array([spec.cell_center(i, j) for i, j in order], np.float32)


def make_rollouts(env, cells, heading="uniform"):
    """Jitted ``(keys (B,), cell index (B,)) -> observations (B, 150, obs)``: episodes of small
    random actions (0.3 of the range) started at random spots of route cells ``cells[i]``
    (+-1.5), heading uniform or fixed to ``heading`` (radians)."""
    import jax

    def roll(key, cell):
        k_r, k_p, k_xy, k_a = jax.random.split(key, 4)
        s = env.reset(k_r)
        s = env._place(s, cells[cell] + jax.random.uniform(k_xy, (2,), minval=-1.5, maxval=1.5), k_p)
        if heading != "uniform":
            s = s.replace(qpos=s.qpos.at[2].set(float(heading)))

        def body(s, k):
            a = jax.random.uniform(k, (env.action_size,), minval=env.action_low,
                                   maxval=env.action_high) * 0.3
            s = env.step(s, a)
            return s, s.obs

        _, obs = jax.lax.scan(body, s, jax.random.split(k_a, 150))
        return obs

    return jax.jit(jax.vmap(roll))


def achieved_pool(rollouts, c, obs_size):
    """The observations (128 * 150, obs) of 128 episodes spread over the first ``c`` route
    cells (``rollouts`` from ``make_rollouts``; the episodes' keys depend on ``c`` only)."""
    import jax
    import jax.numpy as jnp
    which = jnp.asarray(np.resize(np.arange(c), 128))
    return rollouts(jax.random.split(jax.random.PRNGKey(c), 128), which).reshape(-1, obs_size)


def draw_sets(obs, n):
    """Two draws of ``n`` observations of ``obs`` (achieved samples, and the ``like`` states
    the final-goal examples copy)."""
    import jax
    q = obs[jax.random.randint(jax.random.PRNGKey(2), (n,), 0, obs.shape[0])]
    other = obs[jax.random.randint(jax.random.PRNGKey(3), (n,), 0, obs.shape[0])]
    return q, other


def achieved_sets(rollouts, c, n, obs_size):
    """``draw_sets`` of ``n`` from ``achieved_pool(rollouts, c, obs_size)``."""
    return draw_sets(achieved_pool(rollouts, c, obs_size), n)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--env", default="PointNMaze")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--bandwidths", default="0.1,0.2,0.3")
    ap.add_argument("--beta", type=float, default=-20.0)
    ap.add_argument("--kappa", type=float, default=1.0)
    ap.add_argument("--heading", default="uniform",
                    help="'uniform', or a fixed start heading in radians (the point's; a trained "
                         "agent arrives at a goal facing along its corridor)")
    ap.add_argument("--cells", default="",
                    help="comma list of how many route cells the achieved sets cover (default: "
                         "all, all but one, 2/3 and 1/2 of the route)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    try:
        cover_counts = [int(c) for c in args.cells.split(",") if c.strip()]
    except ValueError:
        raise ValueError(f"--cells: a comma list of integers, got {args.cells!r}") from None

    import jax
    import jax.numpy as jnp

    import envs_mjx
    from cqm_jax import curriculum as cur

    env = envs_mjx.make(args.env)
    cells = jnp.asarray(route_cells(env.spec))
    n = args.samples

    rollouts = make_rollouts(env, cells, args.heading)
    examples = {"single": jnp.asarray(env.final_goals, jnp.float32),
                "rest": env.final_goal_samples(jax.random.PRNGKey(4), n)}
    rows = []
    total = int(cells.shape[0])
    bad = [c for c in cover_counts if not 1 <= c <= total]
    if bad:
        raise ValueError(f"--cells: each count must lie in [1, {total}] (the route's cells), got {bad}")
    default_counts = {total, total - 1, max(1, (2 * total) // 3), max(1, total // 2)}
    goals_xy = np.asarray(env.final_goals, np.float32)[:, :2]
    n_goals = goals_xy.shape[0]
    multi_goal = n_goals > 1

    def proj(a, space):  # the full observation, or its x-y alone
        return a if space == "obs" else a[:, :2]

    def add(c, name, space, bw, kl):
        alpha = float(cur.mixture_alpha(jnp.float32(kl), args.beta, args.kappa))
        rows.append(dict(cells_covered=c, of=total, examples=name, space=space, bandwidth=bw,
                         kl=kl, alpha=alpha))

    for c in sorted(set(cover_counts) or default_counts, reverse=True):
        q, other = achieved_sets(rollouts, c, n, env.observation_size)
        ex = dict(examples, like=env.final_goal_samples(jax.random.PRNGKey(5), n, like=other))
        for bw in [float(b) for b in args.bandwidths.split(",")]:
            for space in ("obs", "xy"):
                for name, p in ex.items():
                    add(c, name, space, bw, float(cur.kde_kl(proj(p, space), proj(q, space), bw)))
                if multi_goal:  # the largest of the KLs of each goal's own `like` examples
                    _, largest = cur.kde_kl_by_goal(proj(ex["like"], space), proj(q, space),
                                                    ex["like"][:, :2], goals_xy, bw)
                    add(c, "like_maxgoal", space, bw, float(largest))
    goal_at = [int(i) + 1 for i, c in enumerate(np.asarray(cells))
               if np.any(np.all(np.isclose(c[:2], goals_xy), axis=1))]
    print(f"{args.env}: route of {total} cells (final-goal cells covered from {goal_at} cells on); "
          f"heading {args.heading}; alpha with beta {args.beta}, kappa {args.kappa}")
    covers = sorted({r["cells_covered"] for r in rows}, reverse=True)
    print("| examples | space | bandwidth | " + " | ".join(f"{c}/{total} cells" for c in covers)
          + " |\n|---|---|---:|" + "---:|" * len(covers))
    for name in dict.fromkeys(r["examples"] for r in rows):  # in the order they were added
        for space in ("obs", "xy"):
            for bw in [float(b) for b in args.bandwidths.split(",")]:
                cells_txt = []
                for c in covers:
                    r = next(r for r in rows if r["cells_covered"] == c and r["examples"] == name
                             and r["space"] == space and r["bandwidth"] == bw)
                    cells_txt.append(f"KL {r['kl']:.1f}, a {r['alpha']:.2f}")
                print(f"| {name} | {space} | {bw} | " + " | ".join(cells_txt) + " |")
    save_results(args.out, rows, env=args.env, beta=args.beta, kappa=args.kappa,
                 heading=args.heading)


if __name__ == "__main__":
    main()
