"""Members sharded over several (fake CPU) devices train exactly as on one device.

The 2-device side runs in a subprocess with ``--xla_force_host_platform_device_count=2`` (the
flag must be set before JAX starts): the tiny config with 2 seeds, 2 chunks on a 2-device mesh,
checkpointed and resumed in between; and, on that mesh, a chunk in which only member 1's
learning rates change, which must leave member 0 bitwise as it was. The 1-device reference (the
same 2 chunks, unpartitioned) runs in the test's own process while the subprocess works: it is
the program ``tests/test_train.py`` and the quickstart notebook compile (tiny, 2 seeds), so it
comes from ``shared_jit``'s trainers or the persistent compilation cache instead of a second
compile in the subprocess (the tiny chunk compiles in 43-48 s at the tests' XLA flags; this
test took 115 s of session 23's ``--durations`` run before the change).
"""

import json
import inspect
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import envs_mjx
from cqm_jax import config, sharding, train
from shared_jit import shared_make_train, shared_shard_train

CFG = config.load_preset("tiny").replace(seeds=2)


def summarise(state, met, mesh):
    """What the two sides compare: placement, the chunk's q_mean and success, the critics' sum."""
    leaf = state.members.agent.critic_params
    devs = {d.id for x in jax.tree.leaves(leaf) for d in x.sharding.device_set}
    return {"mesh": int(mesh.devices.size), "state_devices": sorted(devs),
            "q_mean": np.asarray(met["q_mean"]).tolist(),
            "critic_sum": float(sum(np.asarray(x, np.float64).sum() for x in jax.tree.leaves(leaf))),
            "success": np.asarray(met["train_success_any"]).tolist()}


SCRIPT = textwrap.dedent(inspect.getsource(summarise)) + textwrap.dedent("""
    import json, sys, os
    import jax, numpy as np
    from cqm_jax import config, train, checkpoint, sharding
    from cqm_jax.trainer import make_train
    import envs_mjx
    out = sys.argv[1]
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    cfg = config.load_preset("tiny").replace(seeds=2)
    env = envs_mjx.make(cfg.env)
    tr = make_train(cfg, env)
    labels, hp = train.members_of(cfg, {})
    key = jax.random.key(cfg.seed)
    res = {"n_devices": len(jax.devices())}
    init_fn, chunk_fn, hp_d, state_sh, mesh = sharding.shard_train(tr, key, hp, jax.devices()[:2])
    state = init_fn(key)  # committed: both chunks run one compiled program
    state, _ = chunk_fn(state, hp_d)
    checkpoint.save(out + "/ckpt", 1, state, {"chunk": 1, "rows": 0})  # sharded save, restore
    state, _ = checkpoint.restore(out + "/ckpt", jax.eval_shape(tr.init, key), shardings=state_sh)
    state, met = chunk_fn(state, hp_d)
    res["2"] = summarise(state, met, mesh)
    # independence, bitwise: member 1's learning rates scaled changes nothing of member 0
    member0 = lambda st: [np.asarray(x[0]) for x in jax.tree.leaves(st.members.agent.critic_params)]
    base, _ = chunk_fn(init_fn(key), hp_d)
    hp_p = {k: (v.at[1].multiply(10.0) if k in ("critic_lr", "actor_lr") else v) for k, v in hp_d.items()}
    hp_p = jax.device_put(hp_p, jax.tree.map(lambda x: x.sharding, hp_d))
    pert, _ = chunk_fn(init_fn(key), hp_p)
    res["member0_bitwise"] = all(a.tobytes() == b.tobytes() for a, b in zip(member0(base), member0(pert)))
    res["member1_changed"] = not all(np.array_equal(np.asarray(a[1]), np.asarray(b[1])) for a, b in zip(
        jax.tree.leaves(base.members.agent.critic_params), jax.tree.leaves(pert.members.agent.critic_params)))
    json.dump(res, open(out + "/res.json", "w"))
""")


def _one_device(key):
    """The unpartitioned reference: 2 chunks of the tiny 2-seed trainer on this process's one
    device, with the trainer and jitted functions ``shared_jit`` shares with test_train."""
    tr = shared_make_train(CFG, envs_mjx.make(CFG.env), CFG.seeds)
    init_fn, chunk_fn, hp_d, _, mesh = shared_shard_train(tr, key, train.members_of(CFG, {})[1])
    assert mesh.devices.size == 1
    state, _ = chunk_fn(init_fn(key), hp_d)
    state, met = chunk_fn(state, hp_d)
    return summarise(state, met, mesh)


def _run(tmp_path):
    out = tmp_path
    # keep the flags conftest set (the CPU backend's optimisation level): replacing them made
    # this subprocess compile at the default level, the slowest test of the suite
    flags = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip()
    env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    # its output goes to a file, not a pipe that nobody reads while the reference runs
    with open(out / "stderr.txt", "w") as log:
        proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(out)], env=env, cwd=root,
                                stdout=log, stderr=subprocess.STDOUT)
        try:  # the reference runs here while the subprocess traces and compiles its own
            one = _one_device(jax.random.key(CFG.seed))
            proc.wait(timeout=900)
        finally:
            if proc.poll() is None:
                proc.kill()
    assert proc.returncode == 0, (out / "stderr.txt").read_text()[-3000:]
    res = json.loads((out / "res.json").read_text())
    res["1"] = one
    return res


def test_two_devices_match_one(tmp_path):
    res = _run(tmp_path)
    two, one = res["2"], res["1"]
    assert res["n_devices"] == 2 and two["mesh"] == 2
    assert two["state_devices"] == [0, 1]  # the member axis really is split
    assert one["mesh"] == 1 and one["state_devices"] == [0]
    # no communication between members, bitwise: in the 2-device program, member 1 trained
    # with 10x its learning rates leaves every bit of member 0's critic as it was
    assert res["member0_bitwise"] and res["member1_changed"]
    # and the partitioned program computes the numbers of the unpartitioned one, up to fusion:
    # the critics' sum differed by 1.9e-4 relative after 2 chunks with the tests' fast-compile
    # flags (session 13; within 1e-4 at XLA's defaults and at level 0 alone)
    assert abs(two["critic_sum"] - one["critic_sum"]) <= 1e-3 * max(1.0, abs(one["critic_sum"]))
    # The two programs fuse differently, so they differ in the last bits, and discrete choices
    # (code assignments, graph edges at the cutoff, the plan from psi(phi(o_0))) can amplify
    # that over a chunk: q_mean differed by up to 2.4e-5 with start_landmark 0 and 3e-4 with 1
    # (session 7, this CPU). Members swapped or averaged would differ by ~0.4 or more here (the
    # two members' q_means lie 0.75-0.84 apart), so 5e-3 still catches communication.
    assert two["q_mean"] == one["q_mean"] or all(
        abs(a - b) < 5e-3 for ra, rb in zip(two["q_mean"], one["q_mean"]) for a, b in zip(ra, rb))
    assert two["success"] == one["success"]


def test_bad_compiler_options_name_the_field():
    with pytest.raises(ValueError, match="compiler_options: must be a dict or None, got 'O3'"):
        sharding.shard_train(None, None, {}, compiler_options="O3")
