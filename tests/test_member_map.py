"""``member_map``: members run one after another (``lax.map``) give what vmapping them gives.

Why the option exists: vmapping a convolution whose weights differ per member makes it a
grouped convolution, which cuDNN runs far slower (session 35, H200: a PixelEncoder step 0.445 ms
for one member, 6.41 ms for 4 vmapped), so image envs map their members (``member_map`` auto).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cqm_jax import config, train
from cqm_jax.trainer import map_members
from shared_jit import shared_make_train, shared_shard_train


def _f(m, h):
    """A per-member function with a pytree in and out and a member-dependent result."""
    return {"a": jnp.tanh(m["w"] @ m["x"]) * h, "b": jnp.sum(m["x"]) + h}, m["w"].sum() * h


@pytest.mark.parametrize("d", [1, 2, 3, 6])
def test_map_members_equals_vmap_in_member_order(d):
    k1, k2 = jax.random.split(jax.random.key(0))
    members = {"w": jax.random.normal(k1, (6, 4, 5)), "x": jax.random.normal(k2, (6, 5))}
    hp = jnp.arange(6, dtype=jnp.float32) + 1.0
    want = jax.vmap(_f)(members, hp)
    got = jax.jit(lambda m, h: map_members(_f, (m, h), d))(members, hp)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        assert a.shape == b.shape
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)


def test_map_members_refuses_a_device_count_that_does_not_divide():
    with pytest.raises(ValueError, match="d must be >= 1 and divide the 4 members, got 3"):
        map_members(_f, ({"w": jnp.zeros((4, 2, 2)), "x": jnp.zeros((4, 2))}, jnp.ones(4)), 3)


def test_bad_member_map_and_vq_upsample_name_field_and_value():
    base = config.load_preset("tiny")
    with pytest.raises(ValueError, match="member_map.*'scan'"):
        config.validate(base.replace(member_map="scan"))
    with pytest.raises(ValueError, match="vq_upsample.*'nearest'"):
        config.validate(base.replace(vq_upsample="nearest"))


def test_auto_maps_image_members_and_vmaps_state_members():
    cfg = config.load_preset("tiny")
    tr = shared_make_train(cfg, train.make_env(cfg))
    assert tr.member_map() == "vmap"
    assert shared_make_train(cfg.replace(member_map="map"), tr.env).member_map() == "map"
    viz = config.load_preset("tiny-viz")
    assert shared_make_train(viz, train.make_env(viz)).member_map() == "map"


def test_tiny_chunk_mapped_equals_vmapped():
    """Two seeds of the tiny state config, one chunk each way from the same initial state:
    the same metrics and (nearly) the same parameters up to float rounding (batched and single
    matmuls round differently on a CPU)."""
    cfg = config.load_preset("tiny").replace(seeds=2)
    env = train.make_env(cfg)
    _, hp = train.members_of(cfg, {})
    hp = jax.tree.map(jnp.asarray, hp)
    key = jax.random.key(cfg.seed)
    out = {}
    for mode in ("vmap", "map"):
        tr = shared_make_train(cfg.replace(member_map=mode), env)
        # the jits train.run compiles: the vmapped chunk is then test_train's tiny 2-seed
        # program, which the persistent compilation cache holds by the time this file runs
        init_fn, chunk_fn, hp_d, _, _ = shared_shard_train(tr, key, hp)
        out[mode] = chunk_fn(init_fn(key), hp_d)
    (s_v, m_v), (s_m, m_m) = out["vmap"], out["map"]
    assert set(m_v) == set(m_m)
    for name in ("q_mean", "critic_loss", "vq_loss", "train_success_any", "graph_nodes"):
        np.testing.assert_allclose(np.asarray(m_m[name]), np.asarray(m_v[name]),
                                   rtol=1e-3, atol=1e-4, err_msg=name)
    # parameters: Adam turns rounding-level gradient differences into up to one step (lr 1e-3)
    # per update where a gradient is near 0, so a few elements drift by a few steps; nearly
    # all agree
    a = np.concatenate([np.ravel(x) for x in jax.tree.leaves(s_m.members.agent.critic_params)])
    b = np.concatenate([np.ravel(x) for x in jax.tree.leaves(s_v.members.agent.critic_params)])
    close = np.abs(a - b) <= 1e-4 + 1e-3 * np.abs(b)
    assert close.mean() >= 0.95, close.mean()
    assert np.max(np.abs(a - b)) <= 5e-3  # measured 3.1e-3; the members themselves differ by ~0.1
    # and the two members differ (so a map that repeated member 0 would fail above)
    q = np.asarray(m_m["q_mean"])
    assert not np.allclose(q[:, 0], q[:, 1])
