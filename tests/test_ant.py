"""Ant mazes on MJX: contract, MuJoCo C fidelity (with wall contact), walls hold, divergence.

MJX compiles slowly on the CPU (about 30 s per model), so every test of a maze shares one jitted
batched ``step`` (batch ``B``) from a module-scoped fixture, guarded by ``chex.assert_max_traces``.
"""

from __future__ import annotations

import types

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_mjx
from envs_mjx import ant

B = 8  # one batch shape for every jitted call


def _jitted(env):
    def batched_step(state, action):
        return jax.vmap(env.step)(state, action)
    return types.SimpleNamespace(
        env=env, step=jax.jit(chex.assert_max_traces(batched_step, n=1)),
        reset=jax.jit(jax.vmap(env.reset)), local_walls=jax.jit(env.local_walls))


@pytest.fixture(scope="module")
def umaze():
    return _jitted(envs_mjx.make("AntUMaze"))


@pytest.fixture(scope="module")
def two_way():
    return _jitted(envs_mjx.make("Ant2WayMaze"))


def _c_step(j, m, d, action):
    """One env step of MuJoCo C on the env's XML: the same local-wall rule, then mj_step."""
    d.ctrl[:] = action
    wall_substeps = 0
    for _ in range(j.env.frame_skip):
        d.mocap_pos[:] = np.asarray(j.local_walls(jnp.asarray(d.qpos[:2], jnp.float32)))
        mujoco.mj_step(m, d)
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, c.geom2) or ""
                 for c in d.contact[:d.ncon]]
        wall_substeps += any(n.startswith("local_wall") for n in names)
    return wall_substeps


def _set_c(d, qpos, qvel, warm=None):
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    d.qacc_warmstart[:] = 0 if warm is None else warm


def _wall_states(j, key):
    """B UMaze states: 0-4 pushed into walls (-x, -y, the corner, tilted, the inner wall at +y),
    5-7 free. The start cell has walls on -x and -y (faces at -2) and the inner wall at y = +2."""
    s = j.reset(jax.random.split(key, B))
    qpos, qvel = np.array(s.qpos), np.array(s.qvel)
    qpos[0, 0], qvel[0, 0] = -1.0, -3.0
    qpos[1, 1], qvel[1, 1] = -1.0, -3.0
    qpos[2, :2], qvel[2, :2] = -1.0, -2.5
    qpos[3, 0], qpos[3, 3:7], qvel[3, 0] = -1.1, [np.cos(0.5), 0, np.sin(0.5), 0], -2.0
    qpos[4, 1], qvel[4, 1] = 1.0, 3.0
    return s.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel)), qvel[:5, :2].copy()


# ------------------------------------------------------------------ contract (no compile)
def test_registry_shapes_and_goals():
    for name, goals, horizon in (("AntUMaze", [[0, 8]], 350),
                                 ("Ant2WayMaze", [[-4, -4], [4, 4]], 200)):
        env = envs_mjx.make(name)
        assert (env.observation_size, env.action_size) == (29, 8)
        assert env.horizon == horizon and env.goal_radius == 1.0
        np.testing.assert_array_equal(env.action_low, -np.ones(8))
        np.testing.assert_array_equal(env.action_high, np.ones(8))
        assert env.final_goals.shape == (len(goals), 29)
        np.testing.assert_allclose(env.xy(env.final_goals), goals)
        # a goal is the standing pose at the goal cell, at rest
        np.testing.assert_allclose(env.final_goals[:, 2:15],
                                   np.tile(env.qpos0[2:], (len(goals), 1)))
        assert env.qpos0[2] == ant.TORSO_Z and not env.final_goals[:, 15:].any()
        m = env.mj_model
        assert (m.nq, m.nv, m.nu, m.nmocap) == (15, 14, 8, ant.N_LOCAL_WALLS)
        np.testing.assert_allclose(m.actuator_gear[:, 0], ant.GEAR)
        np.testing.assert_allclose(m.actuator_ctrlrange, np.tile([-1.0, 1.0], (8, 1)))
        assert m.opt.timestep == 0.01 and env.frame_skip == 5
        np.testing.assert_allclose(m.dof_armature[6:], 1.0)
        np.testing.assert_allclose(m.dof_damping[6:], 1.0)
    g = envs_mjx.make("AntUMaze").final_goals
    moved = ant.AntMazeEnv.goal_noise_xy(jnp.asarray(g), jnp.ones(2))
    np.testing.assert_allclose(moved[:, :2], g[:, :2] + 1)
    np.testing.assert_array_equal(moved[:, 2:], g[:, 2:])


def test_custom_grid_and_bad_arguments():
    env = envs_mjx.make_maze_env(["BBBB", "BR.B", "B.GB", "BBBB"], agent="ant", horizon=50)
    assert env.name == "AntCustomMaze" and env.horizon == 50
    np.testing.assert_allclose(env.xy(env.final_goals), [[4, 4]])
    for kw, field in (({"solver": "pgs"}, "solver"), ({"cone": "box"}, "cone"),
                      ({"integrator": "rk45"}, "integrator"), ({"horizon": 0}, "horizon"),
                      ({"iterations": 2.5}, "iterations"), ({"max_contact_points": 0},
                                                            "max_contact_points"),
                      ({"goal_radius": -1.0}, "goal_radius"), ({"scale": 2.0}, "scale"),
                      ({"z_range": (1.0, 0.5)}, "z_range"), ({"frame_skip": 0}, "frame_skip")):
        with pytest.raises(ValueError, match=field):
            envs_mjx.make("AntUMaze", **kw)
    with pytest.raises(ValueError, match="grid"):
        envs_mjx.make_maze_env(["BBB", "BRB", "BBB"], agent="ant")


def test_local_walls_equal_full_walls_in_mujoco_c(umaze, two_way):
    """The env's 3 moving wall boxes give the same physics as colliding with every wall cell."""
    rng = np.random.default_rng(0)
    for j in (umaze, two_way):
        env = j.env
        m_loc = mujoco.MjModel.from_xml_string(env.xml)
        m_full = mujoco.MjModel.from_xml_string(env.reference_xml(full_walls=True))
        assert m_full.npair == 13 * len(env.spec.wall_cells()) and m_loc.npair == 13 * 3
        d_loc, d_full = mujoco.MjData(m_loc), mujoco.MjData(m_full)
        free = np.argwhere(env.spec.free)
        worst, wall_substeps = 0.0, 0
        for _ in range(6):
            qpos = env.qpos0 + rng.uniform(-0.1, 0.1, 15)
            qpos[:2] = np.add(env.spec.cell_center(*free[rng.integers(len(free))]),
                              rng.uniform(-1.3, 1.3, 2))
            qvel = 0.1 * rng.normal(size=14)
            _set_c(d_loc, qpos, qvel)
            _set_c(d_full, qpos, qvel)
            for t in range(40):
                if t % 8 == 0:  # kick the torso in a random direction
                    ang = rng.uniform(0, 2 * np.pi)
                    kick = rng.uniform(2, 5) * np.array([np.cos(ang), np.sin(ang)])
                    d_loc.qvel[:2] = d_full.qvel[:2] = kick
                action = rng.uniform(-1, 1, 8)
                wall_substeps += _c_step(j, m_loc, d_loc, action)
                d_full.ctrl[:] = action
                mujoco.mj_step(m_full, d_full, nstep=env.frame_skip)
                worst = max(worst, np.abs(d_loc.qpos - d_full.qpos).max())
        assert wall_substeps > 20, f"{env.name}: too few wall contacts to test ({wall_substeps})"
        assert worst < 1e-6, f"{env.name}: local and full walls differ by {worst}"


# ------------------------------------------------------------------ MJX (compiled once per maze)
def test_fidelity_against_mujoco_c_with_wall_contact(umaze):
    """From the same state and action, one env step (5 physics steps) of the float32 MJX env and
    of MuJoCo C (float64, same XML) agree: qpos within 1e-3, qvel within 5e-2. Measured worst:
    6e-5 and 3.6e-3, float32 rounding amplified by stiff contacts (in float64 the two agree to
    3e-7 / 2e-5); a modelling difference shows as 1e-2 / 1 (the pyramidal cone: 2e-2 / 1.4).
    Envs 0-4 keep being pushed into walls; the C side must see wall contact on many physics
    steps."""
    j = umaze
    m = mujoco.MjModel.from_xml_string(j.env.xml)
    datas = [mujoco.MjData(m) for _ in range(B)]
    s, push = _wall_states(j, jax.random.PRNGKey(1))
    rng = np.random.default_rng(1)
    errs, wall_substeps = [], 0
    for t in range(24):
        if t % 4 == 0:  # keep pushing into the walls
            s = s.replace(qvel=s.qvel.at[:5, :2].set(jnp.asarray(push)))
        action = rng.uniform(-1, 1, (B, 8)).astype(np.float32)
        for b, d in enumerate(datas):
            _set_c(d, np.asarray(s.qpos[b]), np.asarray(s.qvel[b]), np.asarray(s.qacc_warmstart[b]))
            wall_substeps += _c_step(j, m, d, action[b])
        s = j.step(s, jnp.asarray(action))
        errs.append((np.abs(np.asarray(s.qpos) - np.stack([d.qpos for d in datas])).max(),
                     np.abs(np.asarray(s.qvel) - np.stack([d.qvel for d in datas])).max()))
    errs = np.array(errs)
    assert wall_substeps >= 60, f"only {wall_substeps} physics steps with wall contact"
    assert errs[:, 0].max() < 1e-3, f"qpos differs by {errs[:, 0].max()}"
    assert errs[:, 1].max() < 5e-2, f"qvel differs by {errs[:, 1].max()}"
    assert not np.asarray(s.done).any()


def free_run_qpos(j, m, env_steps: int = 5):
    """``(MJX qpos, MuJoCo C qpos)``, each (B, 15), after ``env_steps`` free-running env steps
    of the same random actions from ``_wall_states``' UMaze start, C stepping model ``m``
    (the env's XML, or it with other solver options: ``benchmarks/ant_freerun.py``)."""
    s, _ = _wall_states(j, jax.random.PRNGKey(2))
    datas = [mujoco.MjData(m) for _ in range(B)]
    for b, d in enumerate(datas):
        _set_c(d, np.asarray(s.qpos[b]), np.asarray(s.qvel[b]))
    rng = np.random.default_rng(2)
    for _ in range(env_steps):
        action = rng.uniform(-1, 1, (B, 8)).astype(np.float32)
        for b, d in enumerate(datas):
            _c_step(j, m, d, action[b])
        s = j.step(s, jnp.asarray(action))
    return np.asarray(s.qpos), np.stack([d.qpos for d in datas])


def test_short_rollout_matches_mujoco_c(umaze):
    """Free-running MJX and MuJoCo C from the same start under the same actions stay within
    2e-2 in qpos over 5 env steps (contact events amplify the float32 one-step error)."""
    mjx_qpos, c_qpos = free_run_qpos(umaze, mujoco.MjModel.from_xml_string(umaze.env.xml))
    np.testing.assert_allclose(mjx_qpos, c_qpos, atol=2e-2)


@pytest.mark.parametrize("maze", ["umaze", "two_way"])
def test_walls_hold_and_nothing_nan(maze, request):
    """Kicked random rollouts from all over the maze never put the torso (radius 0.25) more than
    0.05 into a wall cell, and every observation stays finite."""
    j = request.getfixturevalue(maze)
    env = j.env
    key = jax.random.PRNGKey(3)
    s = j.reset(jax.random.split(key, B))
    rng = np.random.default_rng(3)
    free = np.argwhere(env.spec.free)
    start = np.array([env.spec.cell_center(*free[rng.integers(len(free))]) for _ in range(B)])
    s = s.replace(qpos=s.qpos.at[:, :2].set(jnp.asarray(start + rng.uniform(-1.3, 1.3, (B, 2)))))
    r = ant.AntMazeEnv.xy  # torso x-y
    probe = 0.2 * np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [0.7, 0.7], [-0.7, 0.7],
                            [0.7, -0.7], [-0.7, -0.7]])
    for t in range(150):
        if t % 10 == 0:
            ang = rng.uniform(0, 2 * np.pi, B)
            kick = rng.uniform(2, 6, (B, 1)) * np.stack([np.cos(ang), np.sin(ang)], 1)
            s = s.replace(qvel=s.qvel.at[:, :2].set(jnp.asarray(kick, jnp.float32)))
        s = j.step(s, jnp.asarray(rng.uniform(-1, 1, (B, 8)), jnp.float32))
        obs = np.asarray(s.obs)
        assert np.isfinite(obs).all() and np.isfinite(np.asarray(s.reward)).all()
        xy = np.asarray(r(obs))
        inside = env.spec.is_wall_at(*(xy[:, None, :] + probe[None]).transpose(2, 0, 1))
        assert not inside.any(), f"step {t}: torso at {xy[inside.any(1)]} is inside a wall"
    assert not np.asarray(s.info["diverged"]).any()


def test_divergence_ends_the_episode_with_finite_obs(umaze):
    j = umaze
    s = j.reset(jax.random.split(jax.random.PRNGKey(4), B))
    qpos, qvel = np.array(s.qpos), np.array(s.qvel)
    qvel[0] = 1e6  # exploding velocities
    qpos[1, 7] = np.nan  # a NaN joint angle
    qpos[2, 2] = 10.0  # torso far above the walls
    s = s.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel),
                  obs=jnp.asarray(np.concatenate([qpos, qvel[:, :14]], 1)))
    s = j.step(s, jnp.zeros((B, 8)))
    np.testing.assert_array_equal(np.asarray(s.done)[:3], 1)
    np.testing.assert_array_equal(np.asarray(s.info["diverged"])[:3], 1)
    for _ in range(2):  # the returned (sanitised) state steps on without NaN
        obs = np.asarray(s.obs)
        assert np.isfinite(obs).all() and np.abs(obs).max() <= j.env.diverge_limit
        np.testing.assert_array_equal(np.asarray(s.done)[3:], 0)
        np.testing.assert_array_equal(np.asarray(s.info["diverged"])[3:], 0)
        assert np.isfinite(np.asarray(s.qacc_warmstart)).all()
        s = j.step(s, jnp.zeros((B, 8)))
    s = j.step(s.replace(qvel=s.qvel.at[0].set(1e6), qpos=s.qpos.at[1, 7].set(jnp.nan)),
               jnp.zeros((B, 8)))
    np.testing.assert_array_equal(np.asarray(s.done)[:2], 1)
    np.testing.assert_array_equal(np.asarray(s.info["diverged"])[:2], 1)
    assert np.isfinite(np.asarray(s.obs)).all()


def test_jit_vmap_smoke_reward_and_one_trace(umaze):
    j = umaze
    env = j.env
    s = j.reset(jax.random.split(jax.random.PRNGKey(5), B))
    chex.assert_shape(s.obs, (B, 29))
    chex.assert_type([s.obs, s.reward, s.done, s.goal], jnp.float32)
    np.testing.assert_allclose(env.xy(s.obs), 0.0, atol=0.1)  # reset noise at the origin
    np.testing.assert_allclose(np.asarray(s.goal), np.tile(env.final_goals, (B, 1)))
    goal = s.obs + jnp.array([0.9] + [0.0] * 28)  # within the radius: reached
    s2 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(5), B), goal)
    np.testing.assert_array_equal(np.asarray(s2.reward), 0.0)
    np.testing.assert_array_equal(np.asarray(s.reward), -1.0)
    for _ in range(3):  # the same jitted step: one trace only (assert_max_traces)
        s = j.step(s, jnp.ones((B, 8)) * 2.0)  # clipped to the ctrl range
    chex.assert_shape([s.obs, s.goal], (B, 29))
    np.testing.assert_array_equal(np.asarray(s.t), 3)
    assert np.isfinite(np.asarray(s.obs)).all()
    # batched success test over arbitrary leading dims
    obs = jnp.zeros((2, 3, 29))
    goals = obs.at[..., 0].set(jnp.array([0.5, 1.0, 1.5]))
    np.testing.assert_array_equal(np.asarray(env.reward(obs, goals)), [[0, 0, -1]] * 2)
    # done at the horizon
    s = j.step(s.replace(t=jnp.full((B,), env.horizon - 1, jnp.int32)), jnp.zeros((B, 8)))
    np.testing.assert_array_equal(np.asarray(s.done), 1.0)


def test_final_goal_samples_stand_at_the_goal():
    """Final-goal examples of the ant: placed in the success disc with a random yaw (no settling
    steps here: the physics path is the point test's, an ant step costs a 15 s compile); each
    passes the success test, with a unit quaternion and the torso upright."""
    env = envs_mjx.make("Ant2WayMaze")
    g = np.asarray(jax.jit(env.final_goal_samples, static_argnums=(1, 2))(
        jax.random.PRNGKey(0), 64, 0))
    goals = np.asarray(env.final_goals)
    d = np.linalg.norm(g[:, None, :2] - goals[None, :, :2], axis=-1).min(1)
    assert g.shape == (64, 29) and np.all(np.isfinite(g)) and np.all(d <= env.goal_radius)
    np.testing.assert_allclose(np.linalg.norm(g[:, 3:7], axis=1), 1.0, atol=1e-3)
    yaw = 2 * np.arctan2(g[:, 6], g[:, 3])
    assert np.ptp(np.mod(yaw + np.pi, 2 * np.pi)) > 4.0  # headings spread
    assert np.all((g[:, 2] > 0.3) & (g[:, 2] < 1.2))
