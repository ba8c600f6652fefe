"""Waypoint rule (Alg. 1 lines 12-15): advance on reach or after the budget, never past the goal;
usable in a scan vmapped over envs."""
import jax
import jax.numpy as jnp
import numpy as np

from cqm_jax.graph import Plan
from cqm_jax.waypoints import advance_waypoint, init_waypoints


def reached(achieved, goal):
    return jnp.abs(achieved[..., 0] - goal[..., 0]) < 0.5


def make_plan(xs, budgets, count):
    w = jnp.stack([jnp.asarray(xs, jnp.float32), jnp.zeros(len(xs))], -1)
    return Plan(waypoints=w, budgets=jnp.asarray(budgets, jnp.float32),
                count=jnp.asarray(count, jnp.int32), reachable=jnp.asarray(True),
                geodesic_length=jnp.asarray(0.0))


step = jax.jit(lambda s, o, p: advance_waypoint(s, o, p, reached))


def run(plan, positions):
    s, out = init_waypoints(), []
    for x in positions:
        s, goal = step(s, jnp.array([x, 0.0]), plan)
        out.append((int(s.index), int(s.steps_on_current), float(goal[0])))
    return out


def test_budget_timeout_counts_steps_spent():
    plan = make_plan([10.0, 20.0, 30.0, 30.0], [2.0, 2.5, 0.0, 0.0], 3)  # agent stays at x = 0
    out = run(plan, [0.0] * 8)
    assert [o[0] for o in out] == [0, 0, 1, 1, 1, 2, 2, 2]  # 2 steps on w1, ceil(2.5) = 3 on w2
    assert [o[1] for o in out] == [1, 2, 1, 2, 3, 1, 2, 3]
    assert [o[2] for o in out] == [10, 10, 20, 20, 20, 30, 30, 30]


def test_reaching_advances_and_never_past_the_goal():
    plan = make_plan([1.0, 2.0, 3.0, 3.0], [100.0, 100.0, 100.0, 0.0], 3)
    out = run(plan, [0.0, 1.2, 1.3, 2.1, 3.0, 3.0])
    # reached w1 at step 1 -> chase w2 from that step; reach w2 at step 3 -> the goal (last entry)
    assert [o[0] for o in out] == [0, 1, 1, 2, 2, 2]
    assert [o[2] for o in out] == [1, 2, 2, 3, 3, 3]
    assert out[-1][1] == 3  # steps keep counting on the goal
    # a goal-only plan (no waypoints / "without planning") never moves
    solo = make_plan([5.0, 5.0], [0.0, 0.0], 1)
    assert {o[0] for o in run(solo, [5.0, 0.0, 5.0])} == {0}


def test_inside_scan_vmapped_over_envs():
    plans = jax.tree.map(lambda a, b: jnp.stack([a, b]),
                         make_plan([1.0, 2.0, 9.0], [50.0, 50.0, 0.0], 3),
                         make_plan([-3.0, 4.0, 4.0], [3.0, 0.0, 0.0], 2))

    def rollout(plan):
        def body(carry, _):
            wp, x = carry
            wp, goal = advance_waypoint(wp, jnp.array([x, 0.0]), plan, reached)
            x = x + jnp.clip(goal[0] - x, -0.5, 0.5)  # a policy that walks to its goal
            return (wp, x), (wp.index, goal[0])
        _, (idx, goals) = jax.lax.scan(body, (init_waypoints(), jnp.asarray(0.0)), None, length=12)
        return idx, goals

    idx, goals = jax.jit(jax.vmap(rollout))(plans)
    idx, goals = np.asarray(idx), np.asarray(goals)
    assert idx[0, 0] == 0 and idx[0, -1] == 2 and np.all(np.diff(idx[0]) >= 0)
    assert set(goals[0]) == {1.0, 2.0, 9.0}
    # env 1 cannot reach -3 within its budget of 3 steps: moves on by timeout, then stays on 4
    np.testing.assert_array_equal(idx[1], [0, 0, 0] + [1] * 9)
