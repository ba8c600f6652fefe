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
training ever took it there. Works for every env (one final goal: one column), state or image
(no ``buffer_visits`` for images).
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
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error(f"--episodes: must be a positive integer, got {args.episodes}")

    import jax
    import jax.numpy as jnp

    from cqm_jax.train import open_run, restore_run_state

    cfg, labels, hp, env, trainer = open_run(args.run_dir)
    state, _ = restore_run_state(args.run_dir, trainer, step=args.step)
    goals = jnp.asarray(env.final_goals, jnp.float32)
    n = args.episodes

    def member(m, h, key):  # every goal, one after another (the memory of one rollout)
        return jax.lax.map(lambda gk: goal_episodes(trainer, m, h, gk[1], gk[0], n),
                           (goals, jax.random.split(key, goals.shape[0])))

    f = jax.jit(jax.vmap(member, in_axes=(0, 0, None)))
    with trainer.precision():
        out = jax.device_get(f(state.members, hp, jax.random.key(args.seed)))
    steps = int(state.env_steps)
    xy = np.asarray(env.xy(env.final_goals))
    visits = None if trainer.image else np.stack([
        buffer_visits(np.asarray(state.members.buffer.obs[i]), int(state.members.buffer.size[i]),
                      np.asarray(env.final_goals), env.goal_reached) for i in range(len(labels))])
    rows = [dict(member=lab, goal=g, goal_xy=[float(v) for v in xy[g]], env_steps=steps,
                 episodes=n, **{k: float(out[k][i, g]) for k in METRICS},
                 buffer_visits=None if visits is None else float(visits[i, g]))
            for i, lab in enumerate(labels) for g in range(xy.shape[0])]
    print(f"{cfg.env} at {steps:,} env steps: {n} evaluation episodes per member and final goal "
          "(success / success_any / final distance / plans reaching the goal"
          + ("" if visits is None else " / buffer episodes entering its disc") + ")")
    print("| member | " + " | ".join(f"goal {g} ({xy[g, 0]:g}, {xy[g, 1]:g})"
                                     for g in range(xy.shape[0])) + " | mean success |")
    print("|---|" + "---|" * (xy.shape[0] + 1))
    for i, lab in enumerate(labels):
        cells = [f"{out['success'][i, g]:.2f} / {out['success_any'][i, g]:.2f} / "
                 f"{out['final_distance'][i, g]:.1f} / {out['plan_reaches'][i, g]:.2f}"
                 + ("" if visits is None else f" / {visits[i, g]:.3f}")
                 for g in range(xy.shape[0])]
        print(f"| {lab} | " + " | ".join(cells) + f" | {np.mean(out['success'][i]):.2f} |")
    save_results(args.out, rows, run_dir=os.path.abspath(args.run_dir), env=cfg.env)
    return rows


if __name__ == "__main__":
    main()
