"""Vision envs: the JAX ray caster against MuJoCo (mj_ray, and its GL renderer when EGL works),
the cameras against the MJCF cameras, images, and the env contract (jit/vmap, reward on states).

Tolerances (float32 JAX against float64 MuJoCo, same model, same rays):
  geom id    >= 99.5% of the pixels of every image agree (only ties at edges may differ)
  depth      relative error <= 1e-5 where the ids agree (seen: <= 1e-6)
  normal     cosine >= 0.999 where the ids agree
  GL render  >= 99% of pixels same geom (rasterised vs ray-cast edges), depth rel. <= 1e-3 on
             99% of agreeing pixels off the agent (a 24-bit depth buffer), <= 2e-2 on the
             agent (GL's sphere is a tessellated mesh; seen <= 8.6e-3 from the track camera)
"""

import os
import subprocess
import sys

import chex
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs_mjx
from envs_mjx import render as render_lib
from envs_mjx.vision import VisionPointMazeEnv

VIZ = ["PointNMaze-Viz", "PointSpiralMaze-Viz"]
ID_AGREEMENT, DEPTH_RTOL, NORMAL_COS = 0.995, 1e-5, 0.999


# PointNMaze-Viz with the track camera (ours): posed as session 53's probe's high ego camera,
# but along the fixed world heading yaw_deg 30 (not an axis, so a sign slip cannot cancel)
TRACK = dict(camera="track", camera_height=4.0, tilt_deg=60.0, yaw_deg=30.0)


@pytest.fixture(scope="module", params=VIZ + ["PointNMaze-Viz/track"])
def env(request):
    if request.param.endswith("/track"):
        return envs_mjx.make(request.param.split("/")[0], **TRACK)
    return envs_mjx.make(request.param)


def sample_qpos(env, n, seed):
    """(n, 3) agent poses: mostly in free cells (within 1.5 of the centre), the last two
    anywhere over the maze (inside walls too: the ego ray origin then lies in a box)."""
    rng = np.random.default_rng(seed)
    cells = np.argwhere(env.spec.free)[rng.integers(0, env.spec.free.sum(), n)]
    xy = np.array([env.spec.cell_center(i, j) for i, j in cells]) + rng.uniform(-1.5, 1.5, (n, 2))
    x0, x1, y0, y1 = env.spec.extent
    xy[-2:] = rng.uniform((x0, y0), (x1, y1), (2, 2))
    return np.c_[xy, rng.uniform(-np.pi, np.pi, n)].astype(np.float32)


def mj_ray_image(env, qpos, origins, dirs):
    """MuJoCo's own ray cast of every pixel ray: (dist (P,), geom (P,), normal (P, 3))."""
    m = env.render_model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    exclude = env.renderer.scene.agent_body if env.camera.mode == "ego" else -1
    gid, nrm = np.zeros(1, np.int32), np.zeros(3)
    out = np.zeros(len(origins)), np.zeros(len(origins), int), np.zeros((len(origins), 3))
    for k, (o, v) in enumerate(zip(origins.astype(np.float64), dirs.astype(np.float64))):
        out[0][k] = mujoco.mj_ray(m, d, o, v, None, 1, exclude, gid, nrm)
        out[1][k], out[2][k] = gid[0], nrm
    return out


def test_registered_envs_match_the_spec():
    assert set(VIZ) <= set(envs_mjx.list_envs())
    n, s = envs_mjx.make("PointNMaze-Viz"), envs_mjx.make("PointSpiralMaze-Viz")
    assert (n.camera.mode, n.horizon, n.action_mode) == ("ego", 200, "heading")
    assert (s.camera.mode, s.horizon, s.action_mode) == ("topdown", 250, "global_xy")
    np.testing.assert_array_equal(n.final_goals[:, :2], [[0, 8]])
    np.testing.assert_array_equal(s.final_goals[:, :2], [[8, 16]])
    for e in (n, s):
        assert e.goal_radius == 0.5 and e.state_size == 6 and e.final_goals.shape[1] == 6
        assert e.observation_shape == (64, 64, 3) and e.observation_size == 64 * 64 * 3
        assert e.observation_dtype == np.uint8
    # the spiral's agent is drawn larger; its physics body and the wall rule are unchanged
    sphere = mujoco.mj_name2id(s.render_model, mujoco.mjtObj.mjOBJ_GEOM, "pointbody")
    arrow = mujoco.mj_name2id(s.render_model, mujoco.mjtObj.mjOBJ_GEOM, "pointarrow")
    assert s.render_model.geom_size[sphere, 0] == 1.0 and s.render_model.geom_size[arrow, 0] == 1.0
    assert s.inner.mj_model.geom_size[sphere, 0] == 0.5
    np.testing.assert_array_equal(s.inner.segments, envs_mjx.make("PointSpiralMaze").segments)
    # the ego maze's walls have many colours, the top-down maze's one
    walls = n.renderer.scene.box_geoms
    assert len({tuple(c) for c in n.render_model.geom_rgba[walls].round(3)}) >= 12
    assert len({tuple(c) for c in s.render_model.geom_rgba[s.renderer.scene.box_geoms]}) == 1


def test_depth_geom_and_normal_match_mj_ray(env):
    qpos = sample_qpos(env, 8, seed=1)
    t, g, n = map(np.asarray, jax.jit(jax.vmap(env.renderer.cast))(jnp.asarray(qpos)))
    rays = jax.jit(jax.vmap(lambda q: render_lib.camera_rays(env.camera, q)))(jnp.asarray(qpos))
    sphere = int(env.renderer.scene.sphere_geoms[0])
    for k in range(len(qpos)):
        dist, gid, nrm = mj_ray_image(env, qpos[k], *map(np.asarray, (rays[0][k], rays[1][k])))
        tk, gk, nk = t[k].ravel(), g[k].ravel(), n[k].reshape(-1, 3)
        same = gk == gid
        assert same.mean() >= ID_AGREEMENT, (k, qpos[k], same.mean())
        hit = same & (gid >= 0)
        assert np.all(np.isinf(tk[same & (gid < 0)]))
        rel = np.abs(tk[hit] - dist[hit]) / dist[hit]
        assert rel.max() <= DEPTH_RTOL, (k, rel.max())
        cos = np.sum(nk[hit] * nrm[hit], -1)
        assert cos.min() >= NORMAL_COS, (k, cos.min())
        if k < len(qpos) - 2:  # the free-cell poses see a real scene, not a trivial image
            if env.camera.mode == "ego":
                assert len(set(gid.tolist()) - {-1, 0}) >= 1 and (gid == 0).mean() > 0.2
            else:
                assert (gid == sphere).sum() >= 8  # the agent drawn larger is visible


def test_camera_rays_are_the_mjcf_camera(env):
    """Rays from MuJoCo's placement of the MJCF camera (camera_mjcf), built independently."""
    m, d = env.render_model, mujoco.MjData(env.render_model)
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "render_cam")
    size = env.camera.size
    c = 2 * (np.arange(size) + 0.5) / size - 1
    a, b = np.tile(c, size), np.repeat(-c, size)  # row 0 on top
    for q in sample_qpos(env, 3, seed=2):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_camlight(m, d)
        rot, pos = d.cam_xmat[cam].reshape(3, 3), d.cam_xpos[cam]
        if m.cam_projection[cam] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
            h = m.cam_fovy[cam] / 2
            o_ref = pos + h * (a[:, None] * rot[:, 0] + b[:, None] * rot[:, 1])
            d_ref = np.broadcast_to(-rot[:, 2], o_ref.shape)
        else:
            k = np.tan(np.radians(m.cam_fovy[cam]) / 2)
            d_ref = -rot[:, 2] + k * (a[:, None] * rot[:, 0] + b[:, None] * rot[:, 1])
            d_ref = d_ref / np.linalg.norm(d_ref, axis=1, keepdims=True)
            o_ref = np.broadcast_to(pos, d_ref.shape)
        o, v = map(np.asarray, render_lib.camera_rays(env.camera, jnp.asarray(q)))
        np.testing.assert_allclose(o, o_ref, atol=1e-5)
        np.testing.assert_allclose(v, d_ref, atol=1e-6)


_GL_SCRIPT = r"""
import os, sys
os.environ["MUJOCO_GL"] = "egl"
import numpy as np, mujoco
xml, qpos, hide_agent, out = sys.argv[1], np.load(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
m = mujoco.MjModel.from_xml_string(open(xml).read())
if hide_agent:  # the ray caster's bodyexclude: hide the agent's own geoms from its camera
    m.geom_group[m.geom_bodyid == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "torso")] = 5
opt = mujoco.MjvOption()
opt.geomgroup[5] = 0
try:
    r = mujoco.Renderer(m, 64, 64)
except Exception as e:
    print(f"no EGL rendering: {e!r}", file=sys.stderr)
    sys.exit(77)
d = mujoco.MjData(m)
seg, depth = [], []
for q in qpos:
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    r.update_scene(d, camera="render_cam", scene_option=opt)
    r.enable_segmentation_rendering()
    seg.append(r.render().copy())
    r.enable_depth_rendering()
    depth.append(r.render().copy())
np.savez(out, seg=np.array(seg), depth=np.array(depth))
"""


def test_mujoco_gl_renderer_agrees(env, tmp_path):
    """MuJoCo's own OpenGL renderer (EGL, software or GPU) on the same MJCF and camera: geom
    segmentation and depth. Skipped where EGL cannot make a context."""
    qpos = sample_qpos(env, 6, seed=3)[:-2]
    (tmp_path / "m.xml").write_text(env.render_xml)
    np.save(tmp_path / "q.npy", qpos.astype(np.float64))
    (tmp_path / "gl.py").write_text(_GL_SCRIPT)
    env_vars = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    proc = subprocess.run([sys.executable, str(tmp_path / "gl.py"), str(tmp_path / "m.xml"),
                           str(tmp_path / "q.npy"), str(int(env.camera.mode == "ego")),
                           str(tmp_path / "out.npz")], capture_output=True, text=True,
                          env=env_vars, timeout=120)
    if proc.returncode == 77:
        pytest.skip(proc.stderr.strip().splitlines()[-1])
    assert proc.returncode == 0, proc.stderr[-2000:]
    ref = np.load(tmp_path / "out.npz")
    gl_geom = np.where(ref["seg"][..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), ref["seg"][..., 0], -1)
    t, g, _ = map(np.asarray, jax.jit(jax.vmap(env.renderer.cast))(jnp.asarray(qpos)))
    _, dirs = jax.vmap(lambda q: render_lib.camera_rays(env.camera, q))(jnp.asarray(qpos))
    th, tilt = qpos[:, 2], np.radians(env.camera.tilt_deg)
    if env.camera.mode == "track":  # the camera's heading is the world's yaw_deg
        th = np.full_like(th, np.radians(env.camera.yaw_deg))
    if env.camera.mode != "topdown":  # GL depth is along the camera axis, not along the ray
        fwd = np.stack([np.cos(th) * np.cos(tilt), np.sin(th) * np.cos(tilt),
                        -np.sin(tilt) * np.ones_like(th)], -1)
        t = t * np.einsum("bpk,bk->bp", np.asarray(dirs), fwd).reshape(t.shape)
    agent = np.r_[env.renderer.scene.sphere_geoms, env.renderer.scene.agent_box_geoms]
    for k in range(len(qpos)):
        same = g[k] == gl_geom[k]
        assert same.mean() >= 0.99, (k, same.mean())
        hit = same & (g[k] >= 0)
        rel = np.abs(t[k][hit] - ref["depth"][k][hit]) / t[k][hit]
        on_agent = np.isin(g[k][hit], agent)
        assert np.quantile(rel[~on_agent], 0.99) <= 1e-3, (k, np.quantile(rel[~on_agent], 0.99))
        if on_agent.any():  # GL draws the sphere as a tessellated mesh (track: <= 8.6e-3 seen)
            assert rel[on_agent].max() <= 2e-2, (k, rel[on_agent].max())


def test_the_track_camera_sees_a_place_the_same_from_any_heading():
    """The track camera's view of the maze does not turn with the agent: at one x-y and two
    headings every pixel off the agent is the same geom at the same depth; the ego camera's
    view turns, and the track camera sees the agent's arrow turn."""
    track, ego = envs_mjx.make("PointNMaze-Viz", **TRACK), envs_mjx.make("PointNMaze-Viz")
    agent = np.r_[track.renderer.scene.sphere_geoms, track.renderer.scene.agent_box_geoms]
    arrow = track.renderer.scene.agent_box_geoms
    xy = sample_qpos(track, 4, seed=6)[:2, :2]
    for x, y in xy:
        q = jnp.asarray([[x, y, 0.3], [x, y, 2.4]], jnp.float32)
        t, g, _ = map(np.asarray, jax.vmap(track.renderer.cast)(q))
        off = ~np.isin(g[0], agent) & ~np.isin(g[1], agent)
        assert off.mean() > 0.9
        np.testing.assert_array_equal(g[0][off], g[1][off])
        np.testing.assert_allclose(t[0][off], t[1][off], rtol=1e-5)
        assert np.isin(g, arrow).any(axis=(1, 2)).all()  # the heading arrow is in view
        assert (np.isin(g[0], arrow) != np.isin(g[1], arrow)).any()  # and it turned
        ge = np.asarray(jax.vmap(ego.renderer.cast)(q)[1])
        assert (ge[0] != ge[1]).mean() > 0.1


def test_images_and_render_state(env):
    states = np.zeros((2, 3, 6), np.float32)
    states[..., :3] = sample_qpos(env, 6, seed=4).reshape(2, 3, 3)
    imgs = np.asarray(jax.jit(env.render_state)(states))
    assert imgs.shape == (2, 3, 64, 64, 3) and imgs.dtype == np.uint8
    np.testing.assert_array_equal(imgs[1, 2], np.asarray(jax.jit(env.renderer.render)(states[1, 2, :3])))
    assert not np.array_equal(imgs[0, 0], imgs[0, 1])  # different places look different
    assert len(np.unique(imgs[0, 0].reshape(-1, 3), axis=0)) >= 3
    assert env.final_goal_images.shape == (1, 64, 64, 3)
    with pytest.raises(ValueError, match="state_obs"):
        env.render_state(np.zeros((4, 3), np.float32))


def test_vision_env_jit_vmap_smoke():
    """The real PointNMaze-Viz (MJX physics on): jit+vmap, no retrace, images of the states."""
    env = envs_mjx.make("PointNMaze-Viz")
    chex.clear_trace_counter()
    reset = jax.jit(jax.vmap(chex.assert_max_traces(env.reset, n=1)))
    step = jax.jit(jax.vmap(chex.assert_max_traces(env.step, n=1)))
    b = 4
    state = reset(jax.random.split(jax.random.PRNGKey(0), b))
    goal_img = np.asarray(state.goal)
    for i in range(3):
        act = jax.random.uniform(jax.random.PRNGKey(i), (b, 2), minval=env.action_low,
                                 maxval=env.action_high)
        state = step(state, act)
    assert state.obs.shape == (b, 64, 64, 3) and state.obs.dtype == jnp.uint8
    assert state.goal.shape == (b, 64, 64, 3) and state.goal.dtype == jnp.uint8
    assert state.state_obs.shape == (b, 6) and np.all(np.isfinite(state.state_obs))
    assert state.reward.shape == (b,) and np.all(np.asarray(state.inner.t) == 3)
    np.testing.assert_array_equal(np.asarray(state.goal), goal_img)  # goal image kept
    render = jax.jit(env.render_state)
    np.testing.assert_array_equal(np.asarray(state.obs), np.asarray(render(state.state_obs)))
    np.testing.assert_array_equal(goal_img, np.asarray(render(state.goal_state)))
    np.testing.assert_array_equal(goal_img[0], env.final_goal_images[0])


def test_reward_comes_from_the_underlying_state():
    env = envs_mjx.make("PointSpiralMaze-Viz", physics=False)
    near = np.zeros(6, np.float32)
    near[:2] = (1.2, 0.0)  # reachable by one global-x step of 1
    far = env.final_goals[0]
    reset, step, render = jax.jit(env.reset), jax.jit(env.step), jax.jit(env.render_state)
    for goal, want in ((near, 0.0), (far, -1.0)):
        s0 = reset(jax.random.PRNGKey(5), jnp.asarray(goal))
        s1 = step(s0, jnp.array([1.0, 0.0]))
        assert abs(float(s1.state_obs[0] - s0.state_obs[0]) - 1.0) < 1e-5  # global x move
        assert float(s1.reward) == want
        assert float(s1.reward) == float(env.reward(s1.state_obs, s1.goal_state))
        np.testing.assert_array_equal(np.asarray(s1.goal_state), goal)
    # relabelling: the reward of stored states against another stored state as the goal
    states = np.zeros((3, 6), np.float32)
    states[:, :2] = [[0, 0], [0.3, 0.3], [4, 0]]
    np.testing.assert_array_equal(np.asarray(env.reward(states, states[1])), [0.0, 0.0, -1.0])
    # a noisy goal state gets its own (true) image at reset
    noisy = env.goal_noise_xy(jnp.asarray(far), jnp.array([-2.0, 0.0]))
    s = reset(jax.random.PRNGKey(6), noisy)
    np.testing.assert_array_equal(np.asarray(s.goal), np.asarray(render(noisy)))
    assert not np.array_equal(np.asarray(s.goal), env.final_goal_images[0])


def test_goal_heading_random_renders_the_goal_place_from_any_side():
    env = envs_mjx.make("PointNMaze-Viz", physics=False, goal_heading="random")
    reset, render = jax.jit(jax.vmap(env.reset)), jax.jit(env.render_state)
    s = reset(jax.random.split(jax.random.PRNGKey(3), 16))
    goal = np.asarray(s.goal_state)
    np.testing.assert_array_equal(goal[:, :2], np.broadcast_to(env.final_goals[0, :2], (16, 2)))
    np.testing.assert_array_equal(goal[:, 3:], 0.0)
    heading = goal[:, 2]
    assert np.all(np.abs(heading) <= np.pi) and np.ptp(heading) > np.pi  # spread, not pinned
    np.testing.assert_array_equal(np.asarray(s.goal), np.asarray(render(s.goal_state)))
    assert len({np.asarray(g).tobytes() for g in s.goal}) == 16  # each its own view
    # every goal still passes the success test at the goal's x-y, whatever its heading
    at_goal = np.zeros((16, 6), np.float32)
    at_goal[:, :2] = env.final_goals[0, :2]
    assert np.all(np.asarray(jax.vmap(env.goal_reached)(at_goal, s.goal_state)))
    # a goal handed in keeps its heading; "zero" (the default) renders final_goals as they are
    given = reset(jax.random.split(jax.random.PRNGKey(3), 2),
                  jnp.broadcast_to(jnp.asarray(env.final_goals[0]), (2, 6)))
    np.testing.assert_array_equal(np.asarray(given.goal_state), np.stack([env.final_goals[0]] * 2))
    zero = envs_mjx.make("PointNMaze-Viz", physics=False)
    s0 = jax.jit(zero.reset)(jax.random.PRNGKey(3))
    np.testing.assert_array_equal(np.asarray(s0.goal), zero.final_goal_images[0])
    with pytest.raises(ValueError, match="goal_heading"):
        envs_mjx.make("PointNMaze-Viz", goal_heading="north")


def test_in_free_space_is_the_point_s_allowed_region():
    env = envs_mjx.make("PointNMaze-Viz", physics=False)
    xy = np.array([[0, 0], [4, 0], [8, 8], [0, 8], [1.5, 0], [1.7, 0],  # free (open to +x)
                   [0, 1.5], [0, 1.7], [4, 4], [-1.7, 0], [-5, 0], [12, 0]], np.float32)
    want = [True, True, True, True, True, True, True, False, False, False, False, False]
    np.testing.assert_array_equal(np.asarray(env.in_free_space(xy)), want)
    np.testing.assert_array_equal(np.asarray(env.in_free_space(xy.reshape(3, 4, 2))),
                                  np.reshape(want, (3, 4)))
    # random points: allowed exactly when the point env's own wall rule lets it stand there
    rng = np.random.default_rng(0)
    pts = rng.uniform(-2.5, 10.5, (2000, 2)).astype(np.float32)
    box_free = ~np.any([env.spec.is_wall_at(pts[:, 0] + dx, pts[:, 1] + dy)
                        for dx in (-0.4, 0.4) for dy in (-0.4, 0.4)], axis=0)
    np.testing.assert_array_equal(np.asarray(env.in_free_space(pts)), box_free)


def test_bad_arguments_raise_value_errors():
    from envs_mjx import N_MAZE
    with pytest.raises(ValueError, match="camera"):
        VisionPointMazeEnv(N_MAZE, camera="side")
    with pytest.raises(ValueError, match="sphere_radius"):
        VisionPointMazeEnv(N_MAZE, sphere_radius=0.0)
    with pytest.raises(ValueError, match="wall_rgba"):
        VisionPointMazeEnv(N_MAZE, wall_rgba=lambda i, j: (1, 0, 0, 1))
    with pytest.raises(ValueError, match="fov_deg"):
        render_lib.Camera("ego", fov_deg=180.0)
    with pytest.raises(ValueError, match="span"):
        render_lib.Camera("topdown", span=0.0)
    with pytest.raises(ValueError, match="mode"):
        render_lib.Camera("fisheye")
    with pytest.raises(ValueError, match="yaw_deg"):
        render_lib.Camera("track", yaw_deg=float("nan"))
    with pytest.raises(ValueError, match="tilt_deg"):
        render_lib.Camera("track", tilt_deg=90.0)
    capsule = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><geom type="plane" size="5 5 1"/><body name="torso">'
        '<joint type="slide" axis="1 0 0"/><geom name="cap" type="capsule" size="0.2 0.5"/>'
        '</body></worldbody></mujoco>')
    with pytest.raises(ValueError, match="cap"):
        render_lib.scene_from_model(capsule)
