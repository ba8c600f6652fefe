"""Point mazes: a NumPy reference in lockstep, wall safety, maps, goals, jit/vmap smoke."""

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_mjx
from envs_mjx import maze as maze_lib

POINT_ENVS = ["PointNMaze", "PointSpiralMaze", "Point3WayMaze"]


# ----------------------------------------------------------------------------- reference
def ref_segments(grid, scale=4.0, r=0.4):
    """Wall-rule segments written out independently of envs_mjx.maze (bordered grids only)."""
    i0, j0 = next((i, row.index("R")) for i, row in enumerate(grid) if "R" in row)
    out = []
    for i, row in enumerate(grid):
        for j, c in enumerate(row):
            if c != "B":
                continue
            cx, cy = (j - j0) * scale, (i - i0) * scale
            e = scale / 2 + r
            if j + 1 < len(row) and row[j + 1] != "B":
                out.append((cx + e, cy - e, cx + e, cy + e))
            if j - 1 >= 0 and row[j - 1] != "B":
                out.append((cx - e, cy - e, cx - e, cy + e))
            if i + 1 < len(grid) and grid[i + 1][j] != "B":
                out.append((cx - e, cy + e, cx + e, cy + e))
            if i - 1 >= 0 and grid[i - 1][j] != "B":
                out.append((cx - e, cy - e, cx + e, cy - e))
    return np.array(out, np.float64)


def ref_first_crossing(p, q, segs):
    """(t, k) of the first crossing of the move p -> q, or None; touching counts."""
    best = None
    for k, (x1, y1, x2, y2) in enumerate(segs):
        a, b = np.array([x1, y1]), np.array([x2, y2])
        m = np.array([[q[0] - p[0], a[0] - b[0]], [q[1] - p[1], a[1] - b[1]]])
        if abs(np.linalg.det(m)) < 1e-12:
            continue
        t, s = np.linalg.solve(m, a - p)
        if 0 <= t <= 1 and 0 <= s <= 1 and (best is None or t < best[0]):
            best = (t, k)
    return best


def ref_wall_rule(p, q, segs):
    hit = ref_first_crossing(p, q, segs)
    if hit is None:
        return q
    t, k = hit
    c = p + t * (q - p)
    a, b = segs[k, :2], segs[k, 2:]
    n = np.array([-(b - a)[1], (b - a)[0]]) / np.linalg.norm(b - a)
    refl = q - 2 * np.dot(q - a, n) * n
    land = c + 0.8 * (refl - c)
    return p if ref_first_crossing(p, land, segs) is not None else land


class RefPoint:
    """The point rule in NumPy; the physics step is MuJoCo's own C ``mj_step`` on the env's XML."""

    def __init__(self, env, grid):
        self.model = mujoco.MjModel.from_xml_string(env.xml)
        self.model.opt.iterations = 100  # MuJoCo's default, not the env's 4 (must not matter)
        self.data = mujoco.MjData(self.model)
        self.segs = ref_segments(grid)

    def step(self, qpos, qvel, a):
        a = np.clip(a, [-1, -0.25], [1, 0.25])
        old = qpos[:2].copy()
        th = qpos[2] + a[1]
        th = (th + np.pi) % (2 * np.pi) - np.pi
        new = np.array([old[0] + np.cos(th) * a[0], old[1] + np.sin(th) * a[0], th])
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = new
        self.data.qvel[:] = np.clip(qvel, -10, 10)
        mujoco.mj_step(self.model, self.data)
        qpos, qvel = self.data.qpos.copy(), self.data.qvel.copy()
        hit = ref_first_crossing(old, qpos[:2], self.segs) is not None
        qpos[:2] = ref_wall_rule(old, qpos[:2], self.segs)
        return qpos, qvel, hit


@pytest.fixture(scope="module")
def nmaze():
    env = envs_mjx.make("PointNMaze")
    return env, jax.jit(env.reset), jax.jit(env.step)


def test_lockstep_with_numpy_reference(nmaze):
    env, reset, step = nmaze
    ref = RefPoint(env, envs_mjx.N_MAZE)
    rng = np.random.default_rng(0)
    n_hits = 0
    for ep in range(4):
        state = reset(jax.random.key(ep))
        qpos, qvel = np.asarray(state.qpos, np.float64), np.asarray(state.qvel, np.float64)
        for t in range(60):
            # mostly forward at full speed so that walls get hit often
            a = np.array([rng.uniform(0.3, 1.0) * rng.choice([1, -1], p=[0.8, 0.2]),
                          rng.uniform(-0.25, 0.25)])
            qpos, qvel, hit = ref.step(qpos, qvel, a)
            n_hits += hit
            state = step(state, jnp.asarray(a, jnp.float32))
            np.testing.assert_allclose(np.asarray(state.qpos[:2]), qpos[:2], atol=1e-5,
                                       err_msg=f"episode {ep} step {t}")
            # keep both on the exact same state so float32 drift cannot accumulate
            state = state.replace(qpos=jnp.asarray(qpos, jnp.float32), qvel=jnp.asarray(qvel, jnp.float32))
            qpos, qvel = np.asarray(state.qpos, np.float64), np.asarray(state.qvel, np.float64)
    assert n_hits >= 10, f"the action sequences hit walls only {n_hits} times"


@pytest.mark.parametrize("name", POINT_ENVS)
def test_jit_vmap_smoke_and_random_steps_never_enter_walls(name):
    """One jitted program per env (compiling the MJX step is most of the cost): vmapped reset
    and 100 random steps of 100 envs. It traces once for two calls; after the first step every
    env is at t = 1 with a reward in {0, -1}; in all 10,000 random steps nothing is NaN and the
    agent never enters a wall cell nor comes closer than its collision radius to a wall face."""
    chex.clear_trace_counter()
    env = envs_mjx.make(name)
    n_envs, n_steps = 100, 100  # 10,000 random steps

    @jax.jit
    @chex.assert_max_traces(n=1)
    def rollout(keys, k_act):
        states = jax.vmap(env.reset)(keys)

        def body(s, k):
            a = jax.random.uniform(k, (n_envs, 2), minval=env.action_low, maxval=env.action_high)
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.t, s.reward)

        _, out = jax.lax.scan(body, states, jax.random.split(k_act, n_steps))
        return states, out

    for i in range(2):
        keys = jax.random.split(jax.random.key(1 + 10 * i), n_envs)
        s0, (obs, t, reward) = rollout(keys, jax.random.key(2 + 10 * i))
    assert s0.obs.shape == (n_envs, 6) and s0.goal.shape == (n_envs, 6)
    assert obs.shape == (n_steps, n_envs, 6)
    np.testing.assert_array_equal(np.asarray(t[0]), 1)
    assert set(np.asarray(reward[0]).tolist()) <= {0.0, -1.0}
    obs = np.asarray(obs).reshape(-1, 6)
    assert np.isfinite(obs).all()
    assert not env.spec.is_wall_at(obs[:, 0], obs[:, 1]).any()
    # the agent's centre keeps its collision radius from every wall face
    boxes = maze_lib.wall_boxes(env.spec)
    dx = np.maximum(np.abs(obs[:, None, 0] - boxes[None, :, 0]) - boxes[None, :, 2], 0)
    dy = np.maximum(np.abs(obs[:, None, 1] - boxes[None, :, 1]) - boxes[None, :, 3], 0)
    assert np.hypot(dx, dy).min() >= 0.4 - 1e-4
    # the point moves at most 1 per step (plus the reset velocities' drift), so the free-space
    # geodesic between observations k steps apart is at most about k, and never below the chord
    xy = obs[:, :2].astype(np.float64).reshape(n_steps, n_envs, 2)
    for k in (1, 10, 60):
        a, b = xy[:-k].reshape(-1, 2)[::7], xy[k:].reshape(-1, 2)[::7]
        geo = maze_lib.free_space_geodesic(env.spec, a, b)
        assert np.isfinite(geo).all() and (geo <= 1.02 * k + 1e-6).all(), (k, geo.max())
        assert (geo >= np.linalg.norm(a - b, axis=-1) - 1e-9).all()


SPEC_TABLE = {  # name: (size, goals, radius, horizon)
    "PointNMaze": ((12, 12), [[0, 8]], 0.5, 150),
    "PointSpiralMaze": ((12, 20), [[8, 16]], 0.5, 250),
    "Point3WayMaze": ((32, 24), [[24, -8], [24, 0], [24, 8]], 0.5, 200),
}


@pytest.mark.parametrize("name", POINT_ENVS)
def test_maps_match_spec(name):
    size, goals, radius, horizon = SPEC_TABLE[name]
    env = envs_mjx.make(name)
    assert env.spec.size_xy == size
    assert sorted(map(tuple, env.final_goals[:, :2].tolist())) == sorted(map(tuple, goals))
    assert env.spec.cell_center(*env.spec.start_cell) == (0.0, 0.0)
    assert env.goal_radius == radius and env.horizon == horizon
    assert env.observation_size == 6 and env.final_goals.shape == (len(goals), 6)
    reach = maze_lib.reachable_cells(env.spec)
    assert all(reach[i, j] for i, j in env.spec.goal_cells)
    # the MJCF loads and has one box per wall cell
    names = [env.mj_model.geom(g).name for g in range(env.mj_model.ngeom)]
    assert sum(n.startswith("wall_") for n in names) == len(env.spec.wall_cells())


def test_shortest_cell_path():
    spec = envs_mjx.make("PointNMaze").spec  # BBBBB BR..B BBB.B BG..B BBBBB
    assert maze_lib.shortest_cell_path(spec) == [(1, 1), (1, 2), (1, 3), (2, 3), (3, 3), (3, 2),
                                                 (3, 1)]
    spiral = envs_mjx.make("PointSpiralMaze").spec
    path = maze_lib.shortest_cell_path(spiral)
    assert path[0] == spiral.start_cell and path[-1] == spiral.goal_cells[0]
    assert all(abs(a - c) + abs(b - d) == 1 for (a, b), (c, d) in zip(path, path[1:]))
    assert all(spiral.free[i, j] for i, j in path) and len(set(path)) == len(path)
    with pytest.raises(ValueError, match="goal_cell"):
        maze_lib.shortest_cell_path(spec, (0, 0))  # a wall cell: never reached


def test_free_space_geodesic_goes_round_the_walls():
    """PointNMaze (BBBBB BR..B BBB.B BG..B BBBBB, scale 4): the wall row's cells, grown by the
    collision radius 0.4, make one box x in [-6.4, 6.4], y in [1.6, 6.4]. From the start to
    the goal the shortest way bends at its corners (6.4, 1.6) and (6.4, 6.4); in the open it is
    the chord; it is symmetric, and the grown radius lengthens it."""
    spec = envs_mjx.make("PointNMaze").spec
    a = np.array([[0.0, 0.0], [0.0, 0.0], [8.0, 0.0], [0.0, 8.0], [-1.0, 0.5]])
    b = np.array([[0.0, 8.0], [4.0, 0.0], [0.0, 8.0], [0.0, 0.0], [8.0, 1.0]])
    corner = np.hypot(6.4, 1.6)
    want = [2 * corner + 4.8, 4.0, np.hypot(1.6, 6.4) + corner, 2 * corner + 4.8,
            np.hypot(9.0, 0.5)]
    np.testing.assert_allclose(maze_lib.free_space_geodesic(spec, a, b), want, rtol=1e-9)
    np.testing.assert_allclose(maze_lib.free_space_geodesic(spec, [0.0, 0.0], [0.0, 8.0], 0.1),
                               2 * np.hypot(6.1, 1.9) + 4.2, rtol=1e-9)
    spiral = envs_mjx.make("PointSpiralMaze")
    g = maze_lib.free_space_geodesic(spiral.spec, [0.0, 0.0], spiral.final_goals[0, :2])
    # longer than the chord, shorter than the 10 cell steps of the cell path through centres
    assert np.hypot(8, 16) * 1.5 < g[0] < 40.0
    with pytest.raises(ValueError, match="a, b"):
        maze_lib.free_space_geodesic(spec, np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="radius"):
        maze_lib.free_space_geodesic(spec, np.zeros((3, 2)), np.zeros((3, 2)), radius=0.0)


def test_reward_and_goal_test():
    env = envs_mjx.make("PointNMaze")
    a = jnp.array([[0.0, 7.6, 1, 1, 1, 1], [0.0, 7.4, 0, 0, 0, 0]])
    g = jnp.broadcast_to(jnp.asarray(env.final_goals[0]), a.shape)
    np.testing.assert_array_equal(np.asarray(env.reward(a, g)), [0.0, -1.0])
    s = env.reset(jax.random.key(3), goal=jnp.zeros(6))
    assert float(s.reward) == 0.0  # starts within 0.5 of the origin goal


def test_global_xy_action_mode_and_custom_grid():
    grid = ["....", ".R.G", "...."]  # no border: outside the grid counts as wall
    env = envs_mjx.make_maze_env(grid, horizon=20, action_mode="global_xy")
    s = env.reset(jax.random.key(0))
    s = jax.jit(lambda s: jax.lax.fori_loop(0, 30, lambda i, s: env.step(s, jnp.array([0.0, -1.0])), s))(s)
    y = float(s.obs[1])
    assert -4 - 2 + 0.4 - 1e-3 <= y < -4, y  # pressed against the implicit border wall
    assert float(s.done) == 1.0


@pytest.mark.parametrize("grid, match", [
    (["BBB", "BR", "BBB"], "ragged rows: row 1"),
    (["BBBB", "B..B", "BBBB"], "no start"),
    (["BBBB", "BRxB", "BBBB"], "unknown character 'x' at row 1, column 2"),
    (["BBBBB", "BRBGB", "BBBBB"], "goal 'G' at row 1, column 3 is walled off"),
    (["BBBB", "BR.B", "BBBB"], "no goal"),
    (["BBBBB", "BRRGB", "BBBBB"], "2 start cells"),
])
def test_malformed_grids_are_refused(grid, match):
    with pytest.raises(ValueError, match=match):
        envs_mjx.make_maze_env(grid)


def test_unknown_env_lists_known():
    with pytest.raises(ValueError, match="PointNMaze"):
        envs_mjx.make("NoSuchMaze")


def test_final_goal_samples_are_accepted_by_the_success_test():
    """Eq. 6's final-goal examples: env observations of the point at rest at a goal. Every one
    passes the success test for its goal cell, x-y fills the success disc, the heading spreads
    over [-pi, pi], and the velocities are the env's own (reset noise left by physics)."""
    env = envs_mjx.make("Point3WayMaze")
    sample = jax.jit(env.final_goal_samples, static_argnums=(1, 2))
    g = np.asarray(sample(jax.random.PRNGKey(0), 3000, 10))
    goals = np.asarray(env.final_goals)
    d = np.linalg.norm(g[:, None, :2] - goals[None, :, :2], axis=-1)
    assert g.shape == (3000, 6) and np.all(d.min(1) <= env.goal_radius + 1e-6)
    counts = np.bincount(d.argmin(1), minlength=len(goals))
    assert np.all(np.abs(counts / 3000 - 1 / len(goals)) < 0.04)
    assert np.quantile(d.min(1), 0.5) > 0.3  # uniform in the disc: median radius 0.5/sqrt(2)
    assert g[:, 2].min() < -3.0 and g[:, 2].max() > 3.0 and abs(g[:, 2].mean()) < 0.1
    # the env's velocities: the hinge keeps its reset spin N(0, 0.1^2), friction stops x-y
    assert 0.08 < g[:, 5].std() < 0.12 and np.median(np.abs(g[:, 3:5])) < 1e-3
    batch = jax.jit(jax.vmap(env.goal_reached))(g, goals[d.argmin(1)])
    assert np.all(np.asarray(batch))
    with pytest.raises(ValueError, match="n"):
        env.final_goal_samples(jax.random.PRNGKey(0), 0)
    # like=: given observations moved into a success disc, every other entry kept
    like = jax.random.normal(jax.random.PRNGKey(1), (500, 6)) * 3.0
    h = np.asarray(env.final_goal_samples(jax.random.PRNGKey(2), 500, like=like))
    np.testing.assert_array_equal(h[:, 2:], np.asarray(like)[:, 2:])
    dh = np.linalg.norm(h[:, None, :2] - goals[None, :, :2], axis=-1).min(1)
    assert np.all(dh <= env.goal_radius + 1e-6) and np.quantile(dh, 0.5) > 0.3
    with pytest.raises(ValueError, match="like"):
        env.final_goal_samples(jax.random.PRNGKey(2), 400, like=like)
