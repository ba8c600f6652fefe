"""Which final goals does each member reach? Evaluate a run's checkpoint goal by goal.

    python benchmarks/eval_goals.py RUN [--episodes 64] [--step N] [--out eval_goals.json]

The trainer's evaluation draws each episode's final goal uniformly among the env's final goals
(8 episodes per iteration in the CPU configs), so in an n-way maze (Point3WayMaze: 3 goals,
Ant2WayMaze: 2) its ``success`` cannot tell a seed that reaches every goal some of the time
from one that reaches some goals always and the others never. This restores the run's
checkpoint (default the latest) into its exact structure and, for every member and every final
goal, runs ``--episodes`` evaluation episodes as the trainer does (fresh resets, a graph plan
from o_0 to that goal, waypoints followed by the deterministic policy: ``Trainer._rollout``
with no exploration and no random actions) and prints per member and goal: ``success`` (at
o_H), ``success_any`` (some o_t), ``final_distance`` (x-y at o_H) and ``plan_reaches`` (the
share of plans whose graph reaches the goal's node rather than a fallback). Beside them, for
state envs, ``buffer_visits``: the share of the member's RL-buffer episodes (its recent
training episodes, any goal) that entered the goal's success disc at some step, i.e. whether
training ever took it there. Works for every env (one final goal: one column), state or image (image envs' visits read
the states their buffer images show).

``--along-path K`` (session 47) evaluates goals along the maze instead: K points per cell on
the shortest cell path from the start cell to the first final goal's cell (the start itself
left out, the final goal last), each a copy of the final goal with its x-y moved there, with
their free-space geodesic from the origin. It shows how far along the maze a member's policy
(and its plans) still reaches goals, against how far its training episodes went
(``buffer_visits``): does the policy reach goals just beyond what it has visited? (The -Viz
spiral's curricula stall at a frontier they keep reaching.) ``--planning both`` runs every
goal twice, with the member's graph plan and with planning switched off (the policy straight
at the goal; ``planning`` is traced, so one program).
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from benchmarks.results_io import save_results  # noqa: E402

METRICS = ("success", "success_any", "final_distance", "plan_reaches")


def goal_episodes(trainer, m, hp, key, goal, n: int) -> dict:
    """``n`` evaluation episodes of member ``m`` (hparams ``hp``) toward ``goal`` (a final goal
    as the env's ``final_goals`` row holds it): the trainer's evaluation rollout. Returns the
    means of :data:`METRICS` over the episodes."""
    import jax
    import jax.numpy as jnp

    k_reset, k_roll = jax.random.split(key)
    s0 = jax.vmap(lambda k: trainer.env.reset(k, goal))(jax.random.split(k_reset, n))
    off = jnp.zeros((n,), bool)
    ro, plan = trainer._rollout(m, k_roll, hp, s0, off, off)
    met = trainer.baseline.episode_metrics(ro)
    return {"success": met["success"], "success_any": met["success_any"],
            "final_distance": met["final_distance"],
            "plan_reaches": jnp.mean(plan.reachable.astype(jnp.float32))}


def path_goals(spec, final_goal, per_cell: int):
    """``per_cell`` goals per cell step along ``maze.shortest_cell_path`` from the start cell
    to the cell of ``final_goal`` (a goal state; its x-y moved to each point, the rest kept),
    the start left out and the final goal's cell centre last: ``(n, goal_size)`` goals and
    their ``(n, 2)`` x-y."""
    from envs_mjx import maze as maze_lib

    if per_cell < 1:
        raise ValueError(f"along_path: must be a positive integer, got {per_cell}")
    final_goal = np.asarray(final_goal, np.float32)
    cell = spec.cell_of(float(final_goal[0]), float(final_goal[1]))
    centres = np.array([spec.cell_center(i, j) for i, j in
                        maze_lib.shortest_cell_path(spec, (int(cell[0]), int(cell[1])))],
                       np.float32)
    xy = np.concatenate([centres[c] + (centres[c + 1] - centres[c]) * (s / per_cell)
                         for c in range(len(centres) - 1)
                         for s in range(1, per_cell + 1)]).reshape(-1, 2)
    goals = np.repeat(final_goal[None], len(xy), axis=0)
    goals[:, :2] = xy
    return goals, xy


def buffer_visits(obs: np.ndarray, size: int, goals: np.ndarray, reached) -> np.ndarray:
    """Share of the ``size`` filled episodes of a buffer's ``obs`` (n_episodes, H + 1, obs_size)
    with some observation that reaches each of ``goals`` (n_goals, goal_size) by the env's
    batched ``reached(achieved, goal)`` (``env.goal_reached``): (n_goals,)."""
    import jax.numpy as jnp

    if not size:
        return np.zeros(len(goals))
    hit = np.asarray(reached(jnp.asarray(obs[:size, :, None, :]),  # filled slots: the first
                             jnp.asarray(goals)[None, None]))      # ``size``; (E, H + 1, G)
    return np.mean(np.any(hit, axis=1), axis=0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("run_dir")
    ap.add_argument("--episodes", type=int, default=64, help="episodes per member and goal")
    ap.add_argument("--step", type=int, default=None, help="checkpoint step (default: latest)")
    ap.add_argument("--seed", type=int, default=0, help="PRNG seed of the resets and rollouts")
    ap.add_argument("--out", default=None, help="JSON file for the rows (results_io format)")
    ap.add_argument("--along-path", type=int, default=0, metavar="K",
                    help="goals along the maze's shortest cell path, K per cell (0: the final goals)")
    ap.add_argument("--planning", choices=("on", "off", "both"), default="on",
                    help="graph plans as the member's config has them (on), planning switched "
                         "off (off: the policy straight at the goal), or both")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes: must be a positive integer, got {args.episodes}")
    if args.along_path < 0:
        ap.error(f"--along-path: must be a non-negative integer, got {args.along_path}")

    import jax
    import jax.numpy as jnp

    from cqm_jax.train import open_run, restore_run_state
    from envs_mjx import maze as maze_lib

    cfg, labels, hp, env, trainer = open_run(args.run_dir)
    state, _ = restore_run_state(args.run_dir, trainer, step=args.step)
    if args.along_path:
        goal_rows, xy = path_goals(env.spec, env.final_goals[0], args.along_path)
    else:
        goal_rows, xy = np.asarray(env.final_goals, np.float32), np.asarray(env.xy(env.final_goals))
    goals = jnp.asarray(goal_rows, jnp.float32)
    n = args.episodes

    def member(m, h, key):  # every goal, one after another (the memory of one rollout)
        return jax.lax.map(lambda gk: goal_episodes(trainer, m, h, gk[1], gk[0], n),
                           (goals, jax.random.split(key, goals.shape[0])))

    f = jax.jit(jax.vmap(member, in_axes=(0, 0, None)))
    modes = {"on": ("on",), "off": ("off",), "both": ("on", "off")}[args.planning]
    outs = {}
    with trainer.precision():
        for mode in modes:  # planning is traced: "off" reuses the program of "on"
            h = hp if mode == "on" else {**hp, "planning": jnp.zeros_like(hp["planning"])}
            outs[mode] = jax.device_get(f(state.members, h, jax.random.key(args.seed)))
    steps = int(state.env_steps)
    buf = state.members.buffer
    seen = getattr(buf, "states", None)  # image envs: the states their images show
    seen = buf.obs if seen is None else seen
    visits = np.stack([buffer_visits(np.asarray(seen[i]), int(buf.size[i]), goal_rows,
                                     env.goal_reached) for i in range(len(labels))])
    geo = np.asarray(maze_lib.free_space_geodesic(env.spec, np.zeros_like(xy), xy))
    rows = [dict(member=lab, goal=g, goal_xy=[float(v) for v in xy[g]],
                 geodesic_from_origin=float(geo[g]), planning=mode, env_steps=steps, episodes=n,
                 **{k: float(outs[mode][k][i, g]) for k in METRICS},
                 buffer_visits=float(visits[i, g]))
            for mode in modes for i, lab in enumerate(labels) for g in range(xy.shape[0])]
    what = (f"goals along the maze's shortest cell path ({args.along_path} a cell)"
            if args.along_path else "final goal")
    print(f"{cfg.env} at {steps:,} env steps: {n} evaluation episodes per member and {what} "
          "(success / success_any / final distance / plans reaching the goal / buffer episodes "
          "entering its disc)")
    for mode in modes:  # a row per goal, a column per member
        out = outs[mode]
        print(f"planning {mode}")
        print("| goal | x-y | geodesic | " + " | ".join(labels) + " |")
        print("|---|---|---:|" + "---|" * len(labels))
        for g in range(xy.shape[0]):
            cells = [f"{out['success'][i, g]:.2f} / {out['success_any'][i, g]:.2f} / "
                     f"{out['final_distance'][i, g]:.1f} / {out['plan_reaches'][i, g]:.2f}"
                     f" / {visits[i, g]:.3f}" for i in range(len(labels))]
            print(f"| {g} | ({xy[g, 0]:g}, {xy[g, 1]:g}) | {geo[g]:.1f} | " + " | ".join(cells)
                  + " |")
        print("| mean success | | | " + " | ".join(f"{np.mean(out['success'][i]):.2f}"
                                               for i in range(len(labels))) + " |")
    save_results(args.out, rows, run_dir=os.path.abspath(args.run_dir), env=cfg.env)
    return rows


if __name__ == "__main__":
    main()
