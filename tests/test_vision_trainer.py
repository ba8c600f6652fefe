"""CQM on images (-Viz envs): the image buffer, the image agent, landmarks, the KDE on VQ
latents, config validation, and a tiny -Viz run end to end that resumes bitwise.

One config (``configs/tiny-viz.yaml``: 16x16 images, 20-step episodes, one seed) and, as in
``test_train.py``, one Trainer and one set of jitted functions for every run of the module, so
the chunk is traced and compiled once, at conftest's fast-compile flags like every other module
(session 51, alone on this 2-core CPU: compile 44 s and a chunk 1.0 s, against 74 s and 0.4 s
at XLA's defaults; in session 12 the ray caster had run 20x slower at those flags, which
made this module compile at the defaults until then).
"""

import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx
from envs_mjx import render as render_lib
from cqm_jax import checkpoint as ckpt
from cqm_jax import config as config_lib
from cqm_jax import curriculum as curr_lib
from cqm_jax import train
from cqm_jax.agents import make_agent
from cqm_jax.buffer import make_image_buffer
from cqm_jax.trainer import LandmarkState, make_train

from jaxpr_eqns import eqns
from shared_jit import shared_jit, shared_make_train  # noqa: F401 (the autouse fixture)

CFG = config_lib.load_preset("tiny-viz")
IMG = (CFG.image_size, CFG.image_size, 3)


# ---- shared runs: one trainer and jit per config (tests/shared_jit.py) ---------------------------


@pytest.fixture(scope="module")
def env():
    return train.make_env(CFG)


@pytest.fixture(scope="module")
def trainer(env):
    return shared_make_train(CFG, env, CFG.seeds)


def _raw(x):
    return np.asarray(jax.random.key_data(x) if ckpt._is_key(x) else x)


def assert_same_state(a, b):
    fa, ta = jax.tree_util.tree_flatten_with_path(a)
    fb, tb = jax.tree_util.tree_flatten_with_path(b)
    assert ta == tb
    for (path, x), (_, y) in zip(fa, fb):
        assert _raw(x).tobytes() == _raw(y).tobytes(), jax.tree_util.keystr(path)


# ---- image buffer ----------------------------------------------------------------------------------
def _coded_episodes(n_eps, h, start):
    """Images whose every pixel is the step's global index mod 251, states [index, 0, ...]."""
    idx = start + np.arange(n_eps * (h + 1)).reshape(n_eps, h + 1)
    images = np.broadcast_to((idx % 251).astype(np.uint8)[..., None, None, None],
                             (n_eps, h + 1) + IMG)
    states = np.zeros((n_eps, h + 1, 6), np.float32)
    states[..., 0] = idx
    goal_idx = 10_000 + np.arange(n_eps) + start
    goal = np.broadcast_to((goal_idx % 251).astype(np.uint8)[:, None, None, None], (n_eps,) + IMG)
    goal_state = np.zeros((n_eps, 6), np.float32)
    goal_state[:, 0] = goal_idx
    return images, states, goal, goal_state


def test_image_buffer_keeps_states_with_images_and_rewards_from_states():
    h = 6
    buf = make_image_buffer(capacity=4 * h, horizon=h, image_shape=IMG, state_size=6, action_size=2)
    st = buf.init()
    assert st.obs.dtype == jnp.uint8 and st.goal.dtype == jnp.uint8
    for k in range(3):  # 6 episodes into a 4-episode ring
        images, states, goal, goal_state = _coded_episodes(2, h, start=100 * k)
        st = buf.add(st, images, states, jnp.zeros((2, h, 2)), goal, goal_state)
    calls = []

    def reward_fn(achieved, goal):  # a state-only reward: reads x (the index) of both
        calls.append(achieved.shape)
        return -jnp.abs(achieved[:, 0] - goal[:, 0])

    batch, ep, t, fut, rel = jax.jit(
        lambda s, k: buf.sample_her_with_indices(s, k, 256, 0.5, reward_fn, 3))(
        st, jax.random.key(0))
    b = jax.tree.map(np.asarray, batch)
    rel = np.asarray(rel)
    # each image is paired with the state it came from
    for img, s in ((b.obs, b.obs_state), (b.next_obs, b.next_state), (b.goal, b.goal_state)):
        np.testing.assert_array_equal(img[:, 0, 0, 0], (s[:, 0] % 251).astype(np.uint8))
        assert (img == img[:, :1, :1, :1]).all()
    np.testing.assert_array_equal(b.next_state[:, 0], b.obs_state[:, 0] + 1)
    # relabelled goals come from the same episode's future, others are the episode's goal
    step = np.asarray(fut) - np.asarray(t)
    np.testing.assert_array_equal(b.goal_state[rel, 0], b.obs_state[rel, 0] + step[rel])
    assert (b.goal_state[~rel, 0] >= 10_000).all()
    assert 0.3 < rel.mean() < 0.7
    # rewards from the states
    np.testing.assert_allclose(b.reward, -np.abs(b.next_state[:, 0] - b.goal_state[:, 0]))
    assert calls and calls[0][-1] == 6
    # her_redraw_reached on states: with "reached" = within 1.5 in x, a relabelled goal is at
    # least 2 steps ahead of its start, and the last step of an episode is never relabelled
    near = lambda achieved, goal: (jnp.abs(achieved[:, 0] - goal[:, 0]) < 1.5) - 1.0
    rb, _, rt, rfut, rrel = jax.tree.map(np.asarray, buf.sample_her_with_indices(
        st, jax.random.key(2), 512, 1.0, near, 3, redraw_reached=2))
    assert 0.5 < rrel.mean() < 1.0 and not rrel[rt == h - 1].any()
    assert (rb.goal_state[rrel, 0] - rb.obs_state[rrel, 0] >= 2).all()
    np.testing.assert_array_equal(rb.goal[rrel, 0, 0, 0],
                                  (rb.goal_state[rrel, 0] % 251).astype(np.uint8))
    assert (rb.goal_state[~rrel, 0] >= 10_000).all()
    # with_random_goals on images: a goal image with the state it shows, from the filled
    # slots (indices >= 100: the two overwritten episodes are gone), reward from the states
    gb = jax.tree.map(np.asarray, jax.jit(lambda s, k: buf.with_random_goals(
        s, k, batch, 1.0, reward_fn))(st, jax.random.key(3)))
    np.testing.assert_array_equal(gb.goal[:, 0, 0, 0], (gb.goal_state[:, 0] % 251).astype(np.uint8))
    assert (gb.goal_state[:, 0] >= 100).all() and (gb.goal_state[:, 0] < 10_000).all()
    np.testing.assert_allclose(gb.reward, -np.abs(gb.next_state[:, 0] - gb.goal_state[:, 0]))
    np.testing.assert_array_equal(gb.obs, b.obs)
    # the oldest two episodes were overwritten; recent sampling reads the last episodes only
    assert (b.obs_state[:, 0] >= 100).all()
    imgs, states = buf.sample_recent(st, jax.random.key(1), 200, n_recent_episodes=2)
    assert (np.asarray(states)[:, 0] >= 200).all()
    np.testing.assert_array_equal(np.asarray(imgs)[:, 0, 0, 0],
                                  (np.asarray(states)[:, 0] % 251).astype(np.uint8))


def test_image_buffer_with_step_goals_renders_the_goal_acted_on_at_each_step():
    """``step_goal_render`` (config ``stored_goal: conditioned``): a non-relabelled sample's goal
    is the state stored for its step, its image that state rendered; relabelled ones as
    before; episodes added without the step goals are refused."""
    h, seen = 6, []

    def render(states):  # a stand-in renderer: every pixel is x mod 251, as _coded_episodes
        seen.append(states.shape)
        return jnp.broadcast_to((states[:, 0] % 251).astype(jnp.uint8)[:, None, None, None],
                                (states.shape[0],) + IMG)

    buf = make_image_buffer(capacity=4 * h, horizon=h, image_shape=IMG, state_size=6,
                            action_size=2, step_goal_render=render)
    plain = make_image_buffer(capacity=4 * h, horizon=h, image_shape=IMG, state_size=6,
                              action_size=2)
    assert buf.step_goals and not plain.step_goals
    assert plain.init().step_goal_state is None
    assert buf.nbytes() - plain.nbytes() == 4 * h * 6 * 4
    images, states, goal, goal_state = _coded_episodes(4, h, start=0)
    step_goal = np.zeros((4, h, 6), np.float32)
    step_goal[..., 0] = 20_000 + np.arange(4 * h).reshape(4, h)
    with pytest.raises(ValueError, match="step_goal_state"):
        buf.add(buf.init(), images, states, jnp.zeros((4, h, 2)), goal, goal_state)
    with pytest.raises(ValueError, match="step_goal_state"):
        plain.add(plain.init(), images, states, jnp.zeros((4, h, 2)), goal, goal_state, step_goal)
    st = buf.add(buf.init(), images, states, jnp.zeros((4, h, 2)), goal, goal_state, step_goal)
    batch, ep, t, fut, rel = jax.tree.map(np.asarray, jax.jit(
        lambda s, k: buf.sample_her_with_indices(
            s, k, 256, 0.5, lambda a, g: -jnp.abs(a[:, 0] - g[:, 0]), 3))(st, jax.random.key(3)))
    assert 0.3 < rel.mean() < 0.7 and seen
    np.testing.assert_array_equal(batch.goal_state[~rel, 0], 20_000 + ep[~rel] * h + t[~rel])
    np.testing.assert_array_equal(batch.goal_state[rel, 0],
                                  batch.obs_state[rel, 0] + (fut - t)[rel])
    np.testing.assert_array_equal(batch.goal[:, 0, 0, 0],
                                  (batch.goal_state[:, 0] % 251).astype(np.uint8))


# ---- image agent ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def image_agent():
    # nn.Conv explicitly (the CPU default, "auto", is MatmulConv): the tests below read the
    # convolutions of its jaxprs
    agent = make_agent("td3", int(np.prod(IMG)), 2, [-1, -1], [1, 1], hidden=(16, 16),
                       image_shape=IMG, encoder_features=8, encoder_filters=8,
                       encoder_strides=(2, 2), conv_impl="xla")
    return agent, jax.jit(agent.init)(jax.random.key(0))  # jitted: eager dispatch is slower


def test_pairwise_distance_encodes_each_image_once(image_agent):
    agent, st = image_agent
    n, m = 5, 7
    a = jax.random.randint(jax.random.key(1), (n,) + IMG, 0, 256).astype(jnp.uint8)
    b = jax.random.randint(jax.random.key(2), (m,) + IMG, 0, 256).astype(jnp.uint8)
    pair = lambda x, y: agent.pairwise_temporal_distance(st, x, y)
    d = jax.jit(pair)(a, b)
    assert d.shape == (n, m) and bool(jnp.all(jnp.isfinite(d)))
    # same numbers as the elementwise distance on broadcast images
    direct = jax.jit(lambda x, y: agent.temporal_distance(st, x[:, None], y[None]))(a, b)
    np.testing.assert_allclose(d, direct, rtol=1e-5, atol=1e-5)
    # every convolution sees n or m images, never n * m
    conv_batches = [int(np.prod(e.invars[0].aval.shape[:-3]))
                    for e in eqns(jax.make_jaxpr(pair)(a, b))
                    if e.primitive.name == "conv_general_dilated"]
    assert conv_batches and set(conv_batches) <= {n, m}, conv_batches


def test_image_update_trains_critic_encoders_actor_reads_detached(image_agent, env):
    agent, st = image_agent
    from cqm_jax.buffer import Batch
    k = jax.random.split(jax.random.key(3), 4)
    img = lambda kk: jax.random.randint(kk, (8,) + IMG, 0, 256).astype(jnp.uint8)
    batch = Batch(obs=img(k[0]), action=jnp.zeros((8, 2)), next_obs=img(k[1]), goal=img(k[2]),
                  reward=-jnp.ones(8))
    from cqm_jax.baseline import default_baseline_hparams
    hp = default_baseline_hparams("td3")
    new, met = jax.jit(lambda s: agent.update(s, batch, batch, k[3], hp, jnp.int32(0)))(st)
    assert all(bool(jnp.isfinite(v)) for v in met.values())
    assert float(met["actor_updated"]) == 1.0
    enc = lambda p: p["params"]["encoder"]
    for old, upd in ((st.critic_params, new.critic_params), (st.graph_params, new.graph_params)):
        moved = jax.tree.map(lambda x, y: bool(jnp.any(x != y)), enc(old), enc(upd))
        assert all(jax.tree.leaves(moved)), "critic loss must train its encoder"
    assert "encoder" not in new.actor_params["params"]  # the actor has no encoder of its own
    # the actor loss sends no gradient into the critic's encoder
    g = jax.jit(jax.grad(lambda cp: agent.actor_loss(st.actor_params, cp, st.log_alpha, batch.obs,
                                                     batch.goal, k[0], hp)[0]))(st.critic_params)
    assert all(float(jnp.max(jnp.abs(x))) == 0.0 for x in jax.tree.leaves(enc(g)))


@pytest.mark.parametrize("fuse", [True, False])
def test_update_encodes_each_observation_goal_pair_in_one_pass(image_agent, monkeypatch, fuse):
    # fuse_critics on (GPUs by default): every encoder pass of a TD3 update takes an
    # (observation, goal) pair stacked: the agent critic's TD target and step, the actor, the
    # graph target's two critics and its step; off (CPUs): the 12 passes one by one
    import dataclasses
    agent, st = image_agent
    agent = dataclasses.replace(agent, fuse_critics=fuse)
    from cqm_jax import networks
    from cqm_jax.baseline import default_baseline_hparams
    from cqm_jax.buffer import Batch
    k = jax.random.split(jax.random.key(4), 5)
    img = lambda kk: jax.random.randint(kk, (8,) + IMG, 0, 256).astype(jnp.uint8)
    batch = Batch(obs=img(k[0]), action=jnp.zeros((8, 2)), next_obs=img(k[1]), goal=img(k[2]),
                  reward=-jnp.ones(8))
    o, g = agent.normalise_obs(st.norm, batch.obs), agent.normalise_obs(st.norm, batch.goal)
    pair = agent.encode_pair(st.critic_params, o, g)
    for f, x in zip(pair, (o, g)):
        np.testing.assert_allclose(f, agent.encode(st.critic_params, x), rtol=1e-5, atol=1e-6)
    shapes, encode = [], networks.EncodedTwinCritic.encode
    monkeypatch.setattr(networks.EncodedTwinCritic, "encode",
                        lambda self, x: shapes.append(x.shape) or encode(self, x))
    hp = default_baseline_hparams("td3")
    jax.make_jaxpr(lambda s: agent.update(s, batch, batch, k[3], hp, jnp.int32(0),
                                          static_actor=True))(st)
    assert shapes == ([(2, 8) + IMG] * 6 if fuse else [(8,) + IMG] * 12), shapes


def test_random_shift_crops_the_edge_padded_image_at_one_offset_per_image():
    from cqm_jax.agents import random_shift
    pad, (h, w) = 2, IMG[:2]
    imgs = jax.random.randint(jax.random.key(5), (200,) + IMG, 0, 256).astype(jnp.uint8)
    out = np.asarray(jax.jit(random_shift, static_argnums=2)(jax.random.key(6), imgs, pad))
    assert out.shape == imgs.shape and out.dtype == np.uint8
    padded = np.pad(np.asarray(imgs), ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode="edge")
    seen = set()
    for i in range(len(out)):
        hits = [(dy, dx) for dy in range(2 * pad + 1) for dx in range(2 * pad + 1)
                if np.array_equal(out[i], padded[i, dy:dy + h, dx:dx + w])]
        assert len(hits) == 1, (i, hits)  # random images: exactly one crop matches
        seen.add(hits[0])
    assert len(seen) >= 20  # offsets drawn per image over all 25 (200 draws)
    assert random_shift(jax.random.key(6), imgs, 0) is imgs


def test_image_shift_shifts_what_the_update_reads_and_nothing_else(image_agent):
    """With ``image_shift`` the update reads shifted images; the shift key is folded out of the
    update's key, so on images that no shift changes (one colour each: edge padding repeats it)
    the update is the one without (to float rounding: the two programs compile apart), and on
    textured images it is not."""
    import dataclasses
    agent, st = image_agent
    from cqm_jax.baseline import default_baseline_hparams
    from cqm_jax.buffer import Batch
    hp = default_baseline_hparams("td3")
    k = jax.random.split(jax.random.key(7), 5)

    def updated(ag, img):
        batch = Batch(obs=img(k[0]), action=jnp.zeros((8, 2)), next_obs=img(k[1]),
                      goal=img(k[2]), reward=-jnp.ones(8))
        new, _ = jax.jit(lambda s: ag.update(s, batch, batch, k[3], hp, jnp.int32(0)))(st)
        return jax.tree.leaves((new.critic_params, new.graph_params, new.actor_params))

    flat = lambda kk: jnp.broadcast_to(jax.random.randint(kk, (8, 1, 1, 3), 0, 256),
                                       (8,) + IMG).astype(jnp.uint8)
    textured = lambda kk: jax.random.randint(kk, (8,) + IMG, 0, 256).astype(jnp.uint8)
    shifted = dataclasses.replace(agent, image_shift=2)
    gap = lambda a, b: max(float(np.max(np.abs(np.asarray(x) - np.asarray(y))))
                           for x, y in zip(a, b))
    same, apart = (gap(updated(agent, im), updated(shifted, im)) for im in (flat, textured))
    assert same < 1e-6 and apart > 1e-4, (same, apart)
    with pytest.raises(ValueError, match="image_shift"):
        make_agent("td3", int(np.prod(IMG)), 2, [-1, -1], [1, 1], hidden=(16, 16),
                   image_shape=IMG, image_shift=IMG[0] // 2)


def test_config_image_shift_and_conv_impl_reach_the_agent_and_vq(trainer, env):
    from cqm_jax.trainer import make_train
    assert trainer.agent.image_shift == 0 == CFG.image_shift  # off unless asked for
    # "auto": MatmulConv on this CPU backend, in the agent and the VQ-VAE alike
    assert CFG.conv_impl == "auto"
    want = config_lib.resolve_conv_impl("auto")
    assert trainer.agent.critic.conv_impl == want == trainer.vq.encoder_net.conv_impl
    assert want == ("matmul" if jax.default_backend() == "cpu" else "xla")
    tr = make_train(CFG.replace(conv_impl="xla"), env, 1)
    assert tr.agent.critic.conv_impl == tr.vq.decoder_net.conv_impl == "xla"
    tr = make_train(CFG.replace(image_shift=3, conv_impl="matmul"), env, 1)
    assert tr.agent.image_shift == 3
    assert tr.agent.critic.conv_impl == tr.vq.encoder_net.conv_impl == "matmul"
    assert tr.vq.decoder_net.conv_impl == "matmul"
    from cqm_jax import train
    assert train.make_env(CFG).goal_heading == "zero" == CFG.goal_heading
    assert train.make_env(CFG.replace(goal_heading="random")).goal_heading == "random"


def test_the_ego_camera_is_posed_from_the_config():
    """The config's defaults are the env's own pose (same camera, same images); a pose set in
    the config reaches the renderer; a top-down env refuses one, naming the field."""
    from cqm_jax import train
    assert CFG.env == "PointNMaze-Viz"
    own = envs_mjx.make(CFG.env, physics=False, image_size=CFG.image_size)
    assert train.make_env(CFG).camera == own.camera
    cfg = CFG.replace(camera_height=4.0, camera_tilt_deg=60.0, camera_fov_deg=100.0)
    config_lib.validate(cfg, 20)
    cam = train.make_env(cfg).camera
    assert (cam.mode, cam.height, cam.tilt_deg, cam.fov_deg) == ("ego", 4.0, 60.0, 100.0)
    cam = train.make_env(cfg.replace(camera_mode="track")).camera
    assert (cam.mode, cam.height, cam.tilt_deg, cam.yaw_deg) == ("track", 4.0, 60.0, 90.0)
    with pytest.raises(ValueError, match=r"camera_tilt_deg:.*PointSpiralMaze-Viz.*60\.0"):
        config_lib.validate(CFG.replace(env="PointSpiralMaze-Viz", camera_tilt_deg=60.0), 20)


def test_the_ego_camera_envs_are_those_of_the_registry():
    """config.EGO_CAMERA_ENVS (read before any env is built) names exactly the registered image
    envs whose camera is ego-centric, and config.CAMERA_MODES the renderer's agent cameras."""
    ego = [n for n in envs_mjx.list_envs() if config_lib.is_image_env(n)
           and envs_mjx.make(n, physics=False).camera.mode == "ego"]
    assert ego == sorted(config_lib.EGO_CAMERA_ENVS)
    assert config_lib.CAMERA_MODES == render_lib.AGENT_CAMERAS


def test_matmul_convs_give_the_image_agent_the_same_update(image_agent):
    """``conv_impl="matmul"``: the image agent's parameters are those of "xla" and its update
    agrees to float rounding (through Adam's first step, to a fraction of the step); vmapped
    over members it has no convolution, where "xla" has grouped ones."""
    agent, st = image_agent
    from cqm_jax.baseline import default_baseline_hparams
    from cqm_jax.buffer import Batch
    hp = default_baseline_hparams("td3")
    k = jax.random.split(jax.random.key(8), 4)
    img = lambda kk: jax.random.randint(kk, (8,) + IMG, 0, 256).astype(jnp.uint8)
    batch = Batch(obs=img(k[0]), action=jnp.zeros((8, 2)), next_obs=img(k[1]), goal=img(k[2]),
                  reward=-jnp.ones(8))
    mm = make_agent("td3", int(np.prod(IMG)), 2, [-1, -1], [1, 1], hidden=(16, 16),
                    image_shape=IMG, encoder_features=8, encoder_filters=8,
                    encoder_strides=(2, 2), conv_impl="matmul")
    st_mm = jax.jit(mm.init)(jax.random.key(0))
    jax.tree.map(np.testing.assert_array_equal, st.critic_params, st_mm.critic_params)
    np.testing.assert_allclose(jax.jit(agent.embed)(st, batch.obs),
                               jax.jit(mm.embed)(st_mm, batch.obs),
                               rtol=1e-5, atol=1e-5)
    upd = lambda ag, s: jax.jit(lambda s: ag.update(s, batch, batch, k[3], hp, jnp.int32(0)))(s)
    (new, m), (new_mm, m_mm) = upd(agent, st), upd(mm, st_mm)
    np.testing.assert_allclose(m["critic_loss"], m_mm["critic_loss"], rtol=1e-4)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=0, atol=2e-4),
                 new.critic_params, new_mm.critic_params)
    members = lambda ag: jax.vmap(ag.init)(jax.random.split(jax.random.key(9), 2))
    convs = {}
    for name, ag in (("xla", agent), ("matmul", mm)):
        jaxpr = jax.make_jaxpr(jax.vmap(lambda s: ag.update(s, batch, batch, k[3], hp,
                                                             jnp.int32(0), static_actor=True)))(
            members(ag))
        convs[name] = [e.params["feature_group_count"] * e.params["batch_group_count"]
                       for e in eqns(jaxpr) if e.primitive.name == "conv_general_dilated"]
    assert convs["xla"] and max(convs["xla"]) > 1 and convs["matmul"] == [], convs


def test_conv_dtype_bfloat16_runs_the_encoder_convolutions_in_bfloat16(trainer, env):
    """``conv_dtype`` bfloat16: every convolution of the image critic (forward and backward)
    takes bfloat16 operands and nothing else does; parameters keep their float32 values (the
    same initial ones), the Q values come out float32 and near the float32 net's; the
    trainer's config reaches the agent's and the VQ-VAE's convolutions."""
    from cqm_jax import networks
    from cqm_jax.vqvae import ConvDecoder, ConvEncoder
    nets, out, n_convs = {}, {}, {}
    img = jax.random.randint(jax.random.key(5), (4,) + IMG, 0, 256).astype(jnp.uint8)
    act = jnp.zeros((4, 2))
    for name in ("float32", "bfloat16"):
        agent = make_agent("td3", int(np.prod(IMG)), 2, [-1, -1], [1, 1], hidden=(16, 16),
                           image_shape=IMG, encoder_features=8, encoder_filters=8,
                           encoder_strides=(2, 2), conv_dtype=name, conv_impl="xla")
        st = jax.jit(agent.init)(jax.random.key(0))
        nets[name] = st.critic_params
        q = lambda p: agent.critic.apply(p, img, img, act)
        out[name] = tuple(q(st.critic_params)) + (agent.critic.apply(st.critic_params, img,
                                                              method=agent.critic.encode),)
        grad = jax.make_jaxpr(jax.grad(lambda p: jnp.sum(q(p)[0])))(st.critic_params)
        convs = [e for e in eqns(grad) if e.primitive.name == "conv_general_dilated"]
        n_convs[name] = len(convs)
        assert all({v.aval.dtype for v in e.invars} == {jnp.dtype(name)} for e in convs), name
        dots = [e for e in eqns(grad) if e.primitive.name == "dot_general"]
        assert all(v.aval.dtype == jnp.float32 for e in dots for v in e.invars), name
    # 2 convs per encoder, obs and goal: 4 forward, their kernel and input cotangents
    assert n_convs["float32"] == n_convs["bfloat16"] > 4, n_convs
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), nets["float32"],
                 nets["bfloat16"])
    assert all(x.dtype == jnp.float32 for x in jax.tree.leaves(nets["bfloat16"]))
    # the twin Q values (0.05-0.7 here) within 0.01 and the encoder features (tanh, in [-1, 1])
    # within 0.03 (measured: 1.2e-3 and 8e-3), and not bit-equal: bfloat16 did round them
    for a, b, tol in zip(out["float32"], out["bfloat16"], (0.01, 0.01, 0.03)):
        assert b.dtype == jnp.float32
        np.testing.assert_allclose(b, a, atol=tol)
    assert float(jnp.max(jnp.abs(out["float32"][2] - out["bfloat16"][2]))) > 0
    assert trainer.agent.critic.conv_dtype == jnp.float32 and trainer.cfg.conv_dtype == "float32"
    from cqm_jax.trainer import make_train
    tr = make_train(trainer.cfg.replace(conv_dtype="bfloat16"), env, 1)
    assert tr.agent.critic.conv_dtype == jnp.bfloat16
    assert isinstance(tr.vq.encoder_net, ConvEncoder) and isinstance(tr.vq.decoder_net, ConvDecoder)
    assert tr.vq.encoder_net.conv_dtype == jnp.bfloat16 == tr.vq.decoder_net.conv_dtype
    assert networks.PixelEncoder().conv_dtype == jnp.float32  # the default stays float32


# ---- landmarks and KDE ---------------------------------------------------------------------------
def test_landmark_of_each_code_is_a_real_observation_that_quantises_to_it(trainer):
    # candidates: plain-coloured images (an untrained encoder spreads them over several codes),
    # each with a state that names it (x = its index)
    n = 64
    i = jnp.arange(n)
    colour = jnp.stack([i * 4, 255 - i * 4, (i * 37) % 256], -1).astype(jnp.uint8)
    images = jnp.broadcast_to(colour[:, None, None, :], (n,) + IMG)
    states = jnp.zeros((n, 6)).at[:, 0].set(jnp.arange(n, dtype=jnp.float32))
    vq = jax.jit(trainer.vq.init)(jax.random.key(5))
    k = CFG.num_codes
    # codes at the latents of k spread candidates (as dead-code resampling would place them)
    vq = vq.replace(codebook=trainer.vq.encode(vq, images[:: n // k]))
    empty = LandmarkState(image=jnp.zeros((k,) + IMG, jnp.uint8), state=jnp.zeros((k, 6)),
                          filled=jnp.zeros((k,), bool))
    refresh = jax.jit(trainer._refresh_landmarks)
    quantize = jax.jit(lambda v, x: trainer.vq.quantize(v, x)[0])
    lm = refresh(empty, vq, jax.random.key(6), images, states)
    codes = np.asarray(quantize(vq, images))
    filled = np.asarray(lm.filled)
    assert filled.sum() >= 2
    np.testing.assert_array_equal(filled, np.isin(np.arange(k), codes))
    lm_codes = np.asarray(quantize(vq, jnp.concatenate([lm.image] * (n // k))))[:k]
    np.testing.assert_array_equal(lm_codes[filled], np.arange(k)[filled])
    # each landmark is one of the candidates, with that candidate's own state
    for c in np.nonzero(filled)[0]:
        j = int(lm.state[c, 0])
        assert codes[j] == c and (np.asarray(images[j]) == np.asarray(lm.image[c])).all()
    # with candidates of one code only, the other landmarks stay while they still quantise
    # to their code, and are dropped when they no longer do
    one = jnp.broadcast_to(images[:1], images.shape)
    lm2 = refresh(lm, vq, jax.random.key(7), one, jnp.broadcast_to(states[:1], states.shape))
    np.testing.assert_array_equal(np.asarray(lm2.filled), filled)
    vq_moved = vq.replace(codebook=jnp.roll(vq.codebook, 1, axis=0))
    lm3 = refresh(lm, vq_moved, jax.random.key(7), one, jnp.broadcast_to(states[:1], states.shape))
    q3 = np.asarray(quantize(vq_moved, jnp.concatenate([lm3.image] * (n // k))))[:k]
    f3 = np.asarray(lm3.filled)
    np.testing.assert_array_equal(q3[f3], np.arange(k)[f3])


def _disc_states(key, centre, n, radius):
    """``n`` point states with x-y uniform in a disc, any heading, at rest."""
    k_r, k_phi, k_th = jax.random.split(key, 3)
    r = radius * jnp.sqrt(jax.random.uniform(k_r, (n,)))
    phi = jax.random.uniform(k_phi, (n,), minval=-np.pi, maxval=np.pi)
    xy = jnp.asarray(centre)[:2] + jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi)], -1)
    theta = jax.random.uniform(k_th, (n, 1), minval=-np.pi, maxval=np.pi)
    return jnp.concatenate([xy, theta, jnp.zeros((n, 3))], -1)


def test_kde_on_vq_latents_is_finite_and_drops_when_achieved_covers_the_goal(trainer, env):
    vq = jax.jit(trainer.vq.init)(jax.random.key(8))
    g = jnp.asarray(env.final_goals[0])
    assert float(jnp.linalg.norm(g[:2])) > 5
    n = 100
    final = _disc_states(jax.random.key(9), g, n, env.goal_radius)  # final-goal examples
    near = _disc_states(jax.random.key(10), g, n, env.goal_radius)  # achieved at the goal
    start = _disc_states(jax.random.key(11), jnp.zeros(2), n, 1.0)  # achieved at the start
    # eager render (compiling the ray caster costs more than running it here), one call
    imgs = env.render_state(jnp.concatenate([final, near, start]))
    z = jax.jit(lambda x: trainer._vq_latents(vq, x))(imgs)
    assert z.shape == (3 * n, CFG.code_dim)
    z_final, z_near, z_start = z[:n], z[n:2 * n], z[2 * n:]
    kl = jax.jit(curr_lib.kde_kl)
    bw = jnp.float32(CFG.kde_bandwidth)
    kl_far = kl(z_final, z_start, bw)
    kl_cover = kl(z_final, jnp.concatenate([z_start[:n // 2], z_near[:n // 2]]), bw)
    assert np.isfinite(float(kl_far)) and np.isfinite(float(kl_cover))
    assert float(kl_cover) < float(kl_far)


def test_kde_space_reads_the_images_states_pixels_or_encodings(env):
    """``kde_space``: "state" computes Eq. 6's KL on the sampled images' underlying states,
    "pixels" on the flattened images (the same draws as "latent", which encodes the images
    instead); a member whose buffer holds one random episode per env."""
    cfgs = {sp: CFG.replace(kde_space=sp) for sp in ("state", "latent", "pixels")}
    trs = {sp: shared_make_train(c, env, 1) for sp, c in cfgs.items()}
    tr = trs["state"]
    hp = jax.tree.map(lambda x: jnp.asarray(x)[0], train.members_of(cfgs["state"], {})[1])
    # jitted, not eager: op-by-op dispatch of the member's init and the rollout (MJX step and
    # ray caster) cost 52 s of this test against 19 s compiled (session 45)
    m = jax.jit(tr.init_member)(jax.random.key(3))
    s0 = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(4), CFG.num_envs))
    on = jnp.ones(CFG.num_envs, bool)
    ro, _ = jax.jit(lambda mm, h, s: tr._rollout(mm, jax.random.key(5), h, s, on, on))(m, hp, s0)
    m = jax.jit(tr._store)(m, ro)
    ks = jax.random.split(jax.random.key(6), 3)
    got = {sp: float(jax.jit(lambda mm, h, k0, k1, k2, t=t: t.image_kl(mm, k0, k1, k2, h))(
        m, hp, *ks)) for sp, t in trs.items()}
    achieved_img, achieved_states = tr._recent(m, ks[0], CFG.kde_samples)
    _, like = tr._recent(m, ks[1], CFG.kde_samples)
    final_states = env.final_goal_samples(ks[2], CFG.kde_samples, like=like)
    want = float(curr_lib.kde_kl(final_states, achieved_states, hp["kde_bandwidth"]))
    flat = lambda im: np.asarray(im, np.float32).reshape(im.shape[0], -1)
    want_px = float(curr_lib.kde_kl(flat(env.render_state(final_states)), flat(achieved_img),
                                    hp["kde_bandwidth"]))
    assert all(np.isfinite(v) for v in got.values())
    np.testing.assert_allclose(got["state"], want, rtol=1e-4)
    np.testing.assert_allclose(got["pixels"], want_px, rtol=1e-4)
    assert abs(got["latent"] - want) > 1e-3 * abs(want)
    assert abs(got["latent"] - want_px) > 1e-3 * abs(want_px)


def test_image_goal_noise_moves_landmarks_within_free_space_and_renders_them(trainer, env,
                                                                           monkeypatch):
    """``goal_noise`` > 0 for images (ours): each landmark state's x-y moves by at most the noise,
    its image is the render of the moved state, a move into a wall keeps the landmark; the
    renderer enters the traced goal choice only when the config's goal_noise is > 0."""
    n = 48
    states = _disc_states(jax.random.key(20), jnp.array([4.0, 0.0]), n, 1.5)  # bottom corridor
    images = env.render_state(states)  # eager: one call
    noisy = jax.jit(trainer._noisy_image_goals)
    got_s, got_i = noisy(jax.random.key(21), {"goal_noise": jnp.float32(2.0)}, states, images)
    got_s, st = np.asarray(got_s), np.asarray(states)
    moved = np.any(got_s[:, :2] != st[:, :2], axis=1)
    assert 0 < moved.sum() < n  # some moves stay in the corridor, some would enter a wall
    assert np.all(np.abs(got_s[:, :2] - st[:, :2]) <= 2.0 + 1e-6)
    np.testing.assert_array_equal(got_s[:, 2:], st[:, 2:])  # heading and velocities kept
    assert np.all(np.asarray(env.in_free_space(got_s[:, :2])))
    np.testing.assert_array_equal(np.asarray(got_i), np.asarray(env.render_state(got_s)))
    np.testing.assert_array_equal(np.asarray(got_i)[~moved], np.asarray(images)[~moved])
    same_s, _ = noisy(jax.random.key(21), {"goal_noise": jnp.float32(0.0)}, states, images)
    np.testing.assert_array_equal(np.asarray(same_s), st)

    calls = []

    def traced_calls(tr):
        calls.clear()
        hp = jax.tree.map(lambda x: jnp.asarray(x)[0], train.members_of(tr.cfg, {})[1])
        m = jax.eval_shape(tr.init_member, jax.random.key(0))
        s0 = jax.eval_shape(jax.vmap(env.reset), jax.random.split(jax.random.key(1), CFG.num_envs))
        jax.eval_shape(lambda mm, s: tr._choose_goals_image(mm, jax.random.key(2), hp, s,
                                                            jnp.zeros(CFG.num_envs, bool)), m, s0)
        return len(calls)

    orig = type(trainer)._noisy_image_goals
    monkeypatch.setattr(type(trainer), "_noisy_image_goals",
                        lambda self, *a: calls.append(1) or orig(self, *a))
    assert traced_calls(trainer) == 0
    assert traced_calls(shared_make_train(CFG.replace(goal_noise=2.0), env, 1)) == 1
    # sweeping it on from a base of 0 would leave the renderer out: refused, field and value named
    with pytest.raises(ValueError, match=r"goal_noise:.*0\.0"):
        train.member_points(CFG, {"goal_noise": [0.0, 2.0]})
    assert len(train.member_points(CFG.replace(goal_noise=2.0), {"goal_noise": [0.0, 2.0]})) == 2


# ---- validation ----------------------------------------------------------------------------------
@pytest.mark.parametrize("field,value", [("goal_noise", -1.0), ("image_size", 20),
                                         ("goal_heading", "up"),
                                         ("stored_goal", "waypoint"),
                                         ("kde_space", "raw"),
                                         ("landmarks", "replay"), ("vq_buffer_size", 5000),
                                         ("horizon", -1), ("conv_dtype", "float16"),
                                         ("image_shift", 999), ("image_shift", -2),
                                         ("conv_impl", "fft"),
                                         ("camera_height", 0.0), ("camera_tilt_deg", 90.0),
                                         ("camera_fov_deg", 180.0),
                                         ("camera_mode", "topdown")])
def test_bad_image_config_names_field_and_value(field, value):
    bad = CFG.replace(**{field: value})
    with pytest.raises(ValueError, match=rf"{field}:.*{value!r}"):
        config_lib.validate(bad, 20)


def test_matmul_convs_need_the_subpixel_decoder():
    bad = CFG.replace(conv_impl="matmul", vq_upsample="transpose")
    with pytest.raises(ValueError, match=r"conv_impl: 'matmul' needs vq_upsample 'subpixel'"):
        config_lib.validate(bad, 20)
    # "auto" (the default) and "xla" keep the transposed decoder on nn.ConvTranspose
    for impl in ("auto", "xla"):
        config_lib.validate(CFG.replace(conv_impl=impl, vq_upsample="transpose"), 20)


# ---- end to end and resume -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def run_a(tmp_path_factory):
    run_dir = str(tmp_path_factory.mktemp("viz_a"))
    return run_dir, train.run(CFG, run_dir, {}, progress_bar=False)


def test_tiny_viz_run_end_to_end(run_a, env, trainer):
    run_dir, summary = run_a
    sizes = config_lib.derived(CFG, env.horizon)
    assert summary["chunks_done"] == sizes["n_chunks"] == 2
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f]
    assert len(rows) == 2 * CFG.iters_per_chunk
    for r in rows:
        for k, v in r.items():
            if k not in ("env_steps", "kl"):
                assert all(math.isfinite(x) for x in v), (k, v)
    assert rows[-1]["graph_nodes"][0] > 0 and math.isfinite(rows[-1]["kl"][0])
    assert all(r["landmarks_filled"][0] >= r["graph_nodes"][0] for r in rows)
    assert rows[-1]["landmarks_filled"][0] > 0
    for png in ("curves.png", "graph.png", "curriculum_goals.png"):
        with open(os.path.join(run_dir, png), "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n", png
    abstract = jax.eval_shape(trainer.init, jax.random.key(CFG.seed))
    state, _ = ckpt.restore(os.path.join(run_dir, "checkpoints"), abstract)
    m = jax.tree.map(lambda x: x[0], state.members)
    assert m.buffer.obs.dtype == jnp.uint8 and m.vq_buffer is None
    n_ep = int(m.buffer.size)
    assert n_ep == min(trainer.buffer.n_episodes, 2 * CFG.iters_per_chunk * CFG.num_envs)
    lm = m.images.landmarks
    node_states = lm.state[jnp.maximum(m.graph.node_code, 0)]
    # every stored state renders to its stored image: buffer steps, graph nodes (their codes'
    # landmarks) and the curriculum goals handed out last (one render call for all of them)
    states = jnp.concatenate([m.buffer.states[0, :5], node_states, m.last_goals])
    images = jnp.concatenate([m.buffer.obs[0, :5], m.graph.nodes, m.images.last_goal_images])
    rendered = np.asarray(jax.jit(env.render_state)(states))
    mask = np.concatenate([np.ones(5, bool), np.asarray(m.graph.node_mask),
                           np.ones(CFG.num_envs, bool)])
    np.testing.assert_array_equal(rendered[mask], np.asarray(images)[mask])
    assert bool(jnp.all(lm.filled[m.graph.node_code[m.graph.node_mask]]))

def test_tiny_viz_resume_equals_uninterrupted(tmp_path, run_a, trainer):
    ref_dir, _ = run_a
    run_dir = str(tmp_path / "run")
    assert train.run(CFG, run_dir, {}, progress_bar=False, max_chunks=1)["chunks_done"] == 1
    assert train.run(CFG, run_dir, {}, resume=True, progress_bar=False)["chunks_done"] == 1
    abstract = jax.eval_shape(trainer.init, jax.random.key(CFG.seed))
    a, _ = ckpt.restore(os.path.join(ref_dir, "checkpoints"), abstract)
    b, _ = ckpt.restore(os.path.join(run_dir, "checkpoints"), abstract)
    assert_same_state(a, b)
    with open(os.path.join(ref_dir, "metrics.jsonl")) as fa, \
            open(os.path.join(run_dir, "metrics.jsonl")) as fb:
        assert fa.read() == fb.read()


def test_stored_goal_conditioned_stores_the_waypoint_states_the_agent_acted_on(run_a, env,
                                                                              trainer):
    """``stored_goal: conditioned`` on an image env: the rollout records the state of the goal
    acted on at each step (one of its env's planned waypoints, the first at t = 0, whose render
    is the first waypoint's image) and the buffer keeps them; by default it keeps none."""
    from cqm_jax.trainer import hparams_from_config

    cond = make_train(CFG.replace(stored_goal="conditioned"), env, 1)
    assert cond.buffer.step_goals and not trainer.buffer.step_goals
    state, _ = ckpt.restore(os.path.join(run_a[0], "checkpoints"),
                            jax.eval_shape(trainer.init, jax.random.key(CFG.seed)))
    m = jax.tree.map(lambda x: x[0], state.members)
    m = m.replace(buffer=cond.buffer.init())  # the conditioned buffer's structure
    hp = hparams_from_config(cond.cfg)
    s0 = jax.jit(cond._reset)(jax.random.key(4))
    ro, plan = jax.jit(lambda m, k, s: cond._rollout(m, k, hp, s, False, True))(
        m, jax.random.key(5), s0)
    _, wp_states = jax.jit(lambda m, s: cond._plan_image(m, hp, s.obs, s.goal, s.goal_state))(
        m, s0)
    goals, wp_states = np.asarray(ro.goals), np.asarray(wp_states)
    assert goals.shape == (CFG.num_envs, env.horizon, env.state_size)
    for e in range(CFG.num_envs):
        assert all(any(np.array_equal(g, w) for w in wp_states[e]) for g in goals[e]), e
    np.testing.assert_array_equal(goals[:, 0], wp_states[:, 0])
    np.testing.assert_array_equal(np.asarray(env.render_state(ro.goals[:, 0])),
                                  np.asarray(plan.waypoints[:, 0]))
    stored = jax.jit(cond._store)(m, ro).buffer
    np.testing.assert_array_equal(np.asarray(stored.step_goal_state[:CFG.num_envs]), goals)
