"""The CQM trainer end to end on the tiny config: a two-chunk run through ``train.run``, seeds,
determinism, resume, a single trace, the traced ablation switches and ``--ablations`` members,
config validation and checkpoint refusal.

Every compiled run here uses one config (``configs/tiny.yaml`` with two seeds) and, through the
``shared_jit`` fixture, one ``Trainer`` and one set of jitted functions, as one long-lived process
would: after the first ``train.run`` the others neither re-trace (~30 s each on a loaded 2-core
CPU) nor compile. Sharing also keeps the persistent compilation cache (``conftest.py``) useful:
its key hashes the lowered module, whose private function names depend on what the process
traced before, so a re-lowered program can miss the cache and compile again (~100 s).
Validation tests stub out ``make_train``: they prove that the error comes before anything is
built or compiled.
"""

import collections
import dataclasses
import inspect
import json
import math
import os
import shutil

import chex
import jax
import numpy as np
import pytest
from scipy.sparse.csgraph import shortest_path

import envs_mjx
from cqm_jax import checkpoint as ckpt
from cqm_jax import config as config_lib
from cqm_jax import train
from cqm_jax.trainer import make_train

from jaxpr_eqns import eqns
from shared_jit import shared_jit, shared_make_train  # noqa: F401 (the autouse fixture)

CFG = config_lib.load_preset("tiny").replace(seeds=2)
LABELS = ["seed0", "seed1"]


# ---- helpers -----------------------------------------------------------------------------------
def _raw(x):
    x = jax.random.key_data(x) if ckpt._is_key(x) else x
    return np.asarray(x)


def assert_same_state(a, b):
    """Bitwise equality of two RunStates, leaf by leaf (PRNG keys through their raw data)."""
    fa, ta = jax.tree_util.tree_flatten_with_path(a)
    fb, tb = jax.tree_util.tree_flatten_with_path(b)
    assert ta == tb, "state trees differ"
    for (path, x), (_, y) in zip(fa, fb):
        x, y = _raw(x), _raw(y)
        where = jax.tree_util.keystr(path)
        assert x.dtype == y.dtype and x.shape == y.shape, where
        assert x.tobytes() == y.tobytes(), f"{where} differs"


def metrics_lines(run_dir):
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        return f.read().splitlines()


def garble(path):
    """Overwrite a file with the same number of bytes of noise."""
    n = os.path.getsize(path)
    with open(path, "wb") as f:
        f.write(np.random.default_rng(0).integers(0, 256, max(n, 64), np.uint8).tobytes())


# ---- shared runs: one trainer and jit per config (tests/shared_jit.py) ---------------------------


@pytest.fixture(scope="module")
def env():
    return envs_mjx.make(CFG.env)


@pytest.fixture(scope="module")
def trainer(env):
    return shared_make_train(CFG, env, len(LABELS))


@pytest.fixture(scope="module")
def restore(trainer):
    """``restore(run_dir, step=None) -> (RunState, progress)`` from a run's checkpoints."""
    abstract = jax.eval_shape(trainer.init, jax.random.key(CFG.seed))
    return lambda run_dir, step=None: ckpt.restore(os.path.join(run_dir, "checkpoints"),
                                                   abstract, step)


@pytest.fixture(scope="module")
def run_a(tmp_path_factory):
    """The uninterrupted reference run: two chunks through the CLI's host loop."""
    run_dir = str(tmp_path_factory.mktemp("run_a"))
    summary = train.run(CFG, run_dir, {}, progress_bar=False)
    return run_dir, summary


@pytest.fixture(scope="module")
def run_b(tmp_path_factory):
    """The same run again, from the same seed."""
    run_dir = str(tmp_path_factory.mktemp("run_b"))
    return run_dir, train.run(CFG, run_dir, {}, progress_bar=False)


# ---- 1. end to end -----------------------------------------------------------------------------
def test_tiny_run_end_to_end(run_a, env):
    run_dir, summary = run_a
    sizes = config_lib.derived(CFG, env.horizon)
    assert sizes["n_chunks"] == 2
    assert summary["chunks_done"] == 2 and not summary["interrupted"]
    assert summary["members"] == LABELS
    assert summary["env_steps"] == CFG.iters_per_chunk * 2 * sizes["steps_per_iter"]
    # seconds since run() began at each member's crossing (None: never); after the compile
    assert len(summary["wall_s_to_success_0.9"]) == len(LABELS)
    assert all(w is None or w > summary["compile_s"] for w in summary["wall_s_to_success_0.9"])

    rows = [json.loads(line) for line in metrics_lines(run_dir)]
    assert len(rows) == sizes["n_chunks"] * CFG.iters_per_chunk
    assert [r["env_steps"] for r in rows] == [sizes["steps_per_iter"] * (i + 1)
                                              for i in range(len(rows))]
    for r in rows:
        for k, v in r.items():
            if k in ("env_steps", "kl"):  # kl is inf until the first graph rebuild
                continue
            assert len(v) == len(LABELS), k
            assert all(math.isfinite(x) for x in v), (k, r["env_steps"], v)
    assert rows[0]["random_phase"] == [1.0, 1.0]
    # graph_every=2: the world model was rebuilt, so the graph has nodes and alpha a finite KL.
    assert all(n > 0 for n in rows[-1]["graph_nodes"])
    assert all(g >= 0 and math.isfinite(g) for g in rows[-1]["graph_geodesic_max"])
    assert all(math.isfinite(x) for x in rows[-1]["kl"])
    for k in ("success_any", "alpha", "critic_loss", "vq_loss", "graph_critic_loss"):
        assert k in rows[0]
    for k in ("goal_reachable", "eval_goal_reachable"):  # shares of num_envs episodes
        assert all(x in [i / CFG.num_envs for i in range(CFG.num_envs + 1)]
                   for r in rows for x in r[k]), k

    with open(os.path.join(run_dir, "config.json")) as f:
        saved = json.load(f)
    assert config_lib.from_dict(saved["config"]) == CFG
    assert saved["members"] == LABELS and saved["sweeps"] == {} and saved["ablations"] is False
    assert train.load_run_config(run_dir) == (CFG, {}, False)
    for png in ("curves.png", "graph.png"):
        with open(os.path.join(run_dir, png), "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n", png
    assert ckpt.latest_step(os.path.join(run_dir, "checkpoints")) == sizes["n_chunks"]
    assert os.path.isdir(os.path.join(run_dir, "checkpoints", str(sizes["n_chunks"]), "state"))


def test_eval_goals_reads_the_run_along_the_maze(run_a, env):
    """benchmarks/eval_goals.py on the reference run's checkpoint: goals along the maze's
    shortest cell path (one a cell), plans on and off, every member; the last goal is the
    final goal, the shares lie in [0, 1] and success <= success_any."""
    import sys
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "benchmarks"))
    import eval_goals

    rows = eval_goals.main([run_a[0], "--episodes", "2", "--along-path", "1", "--planning", "both"])
    n_goals = len(envs_mjx.maze.shortest_cell_path(env.spec)) - 1
    assert len(rows) == 2 * len(LABELS) * n_goals
    assert {(r["planning"], r["member"]) for r in rows} == {(p, m) for p in ("on", "off")
                                                            for m in LABELS}
    last = [r for r in rows if r["goal"] == n_goals - 1]
    np.testing.assert_allclose([r["goal_xy"] for r in last],
                               np.broadcast_to(np.asarray(env.final_goals[0][:2]), (len(last), 2)))
    for r in rows:
        assert 0.0 <= r["success"] <= r["success_any"] <= 1.0
        assert 0.0 <= r["buffer_visits"] <= 1.0 and r["geodesic_from_origin"] > 0.0


# ---- 2. seeds ----------------------------------------------------------------------------------
def test_vmapped_seeds_differ(run_a, restore, trainer):
    run_dir, _ = run_a
    state, _ = restore(run_dir)
    m = state.members
    for name, tree in (("actor params", m.agent.actor_params), ("critic params", m.agent.critic_params),
                       ("vq params", m.vq), ("rl buffer", m.buffer.obs)):
        leaves = [np.asarray(x) for x in jax.tree.leaves(tree)
                  if not jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)]
        assert any(not np.array_equal(x[0], x[1]) for x in leaves), f"{name} equal across seeds"
    rows = [json.loads(line) for line in metrics_lines(run_dir)]
    assert any(r["critic_loss"][0] != r["critic_loss"][1] for r in rows)
    # A different root seed gives different members too.
    init = jax.jit(trainer.init)
    a0, a1 = (jax.tree.leaves(init(jax.random.key(k)).members.agent.actor_params) for k in (0, 1))
    assert any(not np.array_equal(x, y) for x, y in zip(a0, a1))


# ---- 3. determinism ----------------------------------------------------------------------------
def test_sweep_points_share_their_seeds(env):
    """Two sweep points x 2 seeds: ``seed s`` of both points starts bitwise equal (paired
    comparisons), the two seeds of one point differ."""
    tr = make_train(CFG, env, 2 * CFG.seeds)
    members = jax.jit(tr.init)(jax.random.key(CFG.seed)).members
    member = lambda i: jax.tree.map(lambda x: x[i], members)
    for s in range(CFG.seeds):
        assert_same_state(member(s), member(CFG.seeds + s))
    a, b = member(0).agent.critic_params, member(1).agent.critic_params
    assert any(np.any(np.asarray(x) != np.asarray(y))
               for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


def test_same_seed_twice_is_identical(run_a, run_b, restore):
    """Two runs from the same seed: bitwise the same states (every checkpoint) and metrics."""
    (dir_a, sum_a), (dir_b, sum_b) = run_a, run_b
    assert metrics_lines(dir_a) == metrics_lines(dir_b)
    for step in (1, 2):
        (state_a, prog_a), (state_b, prog_b) = restore(dir_a, step), restore(dir_b, step)
        assert prog_a == prog_b == {"chunk": step, "rows": step * CFG.iters_per_chunk}
        assert_same_state(state_a, state_b)
    assert sum_a["success_any"] == sum_b["success_any"]


# ---- 4. resume ---------------------------------------------------------------------------------
def test_resume_equals_uninterrupted(tmp_path, run_a, restore):
    ref_dir, _ = run_a
    run_dir = str(tmp_path / "run")
    # a limit shorter than any chunk stops the run after its first chunk (one always runs)
    first = train.run(CFG, run_dir, {}, progress_bar=False, time_limit=1e-6)
    assert first["chunks_done"] == 1 and first["stopped_by_time_limit"]
    assert ckpt.latest_step(os.path.join(run_dir, "checkpoints")) == 1
    assert metrics_lines(run_dir) == metrics_lines(ref_dir)[:CFG.iters_per_chunk]
    # A row written after the last checkpoint (a crash mid-way) must not survive the resume.
    with open(os.path.join(run_dir, "metrics.jsonl"), "a") as f:
        f.write('{"env_steps": -1}\n')

    second = train.run(CFG, run_dir, {}, resume=True, progress_bar=False)
    assert second["chunks_done"] == 1 and second["env_steps"] == run_a[1]["env_steps"]
    assert not second["stopped_by_time_limit"]
    assert metrics_lines(run_dir) == metrics_lines(ref_dir)
    state, progress = restore(run_dir)
    ref_state, ref_progress = restore(ref_dir)
    assert progress == ref_progress
    assert_same_state(state, ref_state)
    # The mid-run checkpoint equals the reference's too.
    assert_same_state(restore(run_dir, 1)[0], restore(ref_dir, 1)[0])


def test_resume_of_finished_run_does_nothing(tmp_path, run_a, restore):
    run_dir = str(tmp_path / "copy")
    shutil.copytree(run_a[0], run_dir)
    summary = train.run(CFG, run_dir, {}, resume=True, progress_bar=False)
    assert summary["chunks_done"] == 0 and summary["env_steps"] == run_a[1]["env_steps"]
    assert metrics_lines(run_dir) == metrics_lines(run_a[0])
    assert ckpt.latest_step(os.path.join(run_dir, "checkpoints")) == 2
    assert_same_state(restore(run_dir)[0], restore(run_a[0])[0])


# ---- 5. one trace ------------------------------------------------------------------------------
def test_train_chunk_traces_once(trainer):
    """``jit(train_chunk)`` traces once: its output state has exactly the input's types (shape,
    dtype, weak type, tree), so chunk after chunk reuses the first trace; so do a sweep's new
    hyperparameter values (hyperparameters are traced inputs).
    ``trace`` only traces (no lowering, no compile); a second trace raises inside
    ``assert_max_traces``."""
    chex.clear_trace_counter()
    chunk = jax.jit(chex.assert_max_traces(trainer.train_chunk, n=1), donate_argnums=0)
    _, hp = train.members_of(CFG, {})
    abstract = jax.eval_shape(trainer.init, jax.random.key(CFG.seed))
    out, met = chunk.trace(abstract, hp).out_info  # the one trace
    assert jax.tree.structure(out) == jax.tree.structure(abstract)
    kind = lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False))  # key arrays have none
    assert jax.tree.leaves(jax.tree.map(kind, out)) == jax.tree.leaves(jax.tree.map(kind, abstract))
    assert met["critic_loss"].shape == (CFG.iters_per_chunk, len(LABELS))
    chunk.trace(out, hp)  # chunk 2 onwards: no retrace

    labels, hp_sweep = train.members_of(CFG.replace(seeds=1), {"critic_lr": [3e-4, 1e-3]})
    assert labels == ["critic_lr=0.0003/seed0", "critic_lr=0.001/seed0"]
    np.testing.assert_allclose(hp_sweep["critic_lr"], [3e-4, 1e-3])
    chunk.trace(out, hp_sweep)  # same member count, new values: no retrace

    # the ablation switches are traced too: members with and without curriculum, same program
    labels, hp_ablate = train.members_of(CFG.replace(seeds=1), train.parse_sweeps(
        ["curriculum=0,1"]))
    assert labels == ["curriculum=0/seed0", "curriculum=1/seed0"]
    np.testing.assert_array_equal(hp_ablate["curriculum"], [0.0, 1.0])
    chunk.trace(out, hp_ablate)


def test_restored_state_has_the_types_of_a_fresh_one(trainer, restore, run_a):
    """A checkpoint keeps shapes and dtypes but not JAX's weak types, so a weak-typed leaf in the
    state makes the restored state a different jit signature: every resume re-traces and compiles
    a second train-chunk program (the resume test above then spends a whole extra compile)."""
    abstract = jax.eval_shape(trainer.init, jax.random.key(CFG.seed))
    restored, _ = restore(run_a[0])
    kind = lambda x: (x.shape, x.dtype, getattr(x, "weak_type", False))  # key arrays have none
    flat = jax.tree_util.tree_flatten_with_path(abstract)[0]
    weak = [jax.tree_util.keystr(p) for p, x in flat if x.weak_type]
    assert not weak, f"weak-typed state leaves, not weak once restored: {weak}"
    assert jax.tree.map(kind, restored) == jax.tree.map(kind, abstract)


# ---- 5b. ablation switches -------------------------------------------------------------------
def test_ablation_switches_off_in_the_compiled_trainer(run_copy, run_a):
    """All four switches off as traced values of the same compiled program (no new compile):
    resume the reference run at chunk 1 with a one-point sweep. Then every goal is the final
    goal, every plan the goal alone, and alpha is 0 from the next rebuild on (the last row;
    the reference's alpha there is > 0)."""
    shutil.rmtree(os.path.join(run_copy, "checkpoints", "2"))
    off = {f: [0.0] for f in config_lib.SWITCHES}
    summary = train.run(CFG, run_copy, off, resume=True, progress_bar=False)
    assert summary["chunks_done"] == 1
    assert summary["members"] == ["curriculum=0,use_graph=0,planning=0,goal_convergence=0/seed"
                                  + str(s) for s in range(2)]
    n = CFG.iters_per_chunk
    rows = [json.loads(line) for line in metrics_lines(run_copy)][n:]
    ref = [json.loads(line) for line in metrics_lines(run_a[0])][n:]
    assert len(rows) == len(ref) == n
    for r in rows:
        assert r["final_goal_share"] == [1.0, 1.0] and r["waypoints"] == [1.0, 1.0]
        assert all(math.isfinite(x) for x in r["critic_loss"] + r["success_any"])
    assert rows[-1]["alpha"] == [0.0, 0.0]
    assert all(a > 0 for a in ref[-1]["alpha"])


def _member_with_full_vq_buffer(trainer):
    """Member 0 of a fresh state, its VQ buffer filled with N(0, 3^2) observations."""
    state = jax.jit(trainer.init)(jax.random.key(0))
    m = jax.tree.map(lambda x: x[0], state.members)
    obs = m.vq_buffer.obs
    return m.replace(vq_buffer=m.vq_buffer.replace(
        obs=3.0 * jax.random.normal(jax.random.key(1), obs.shape, obs.dtype),
        size=jax.numpy.int32(obs.shape[0])))


def test_early_resample_redraws_only_the_unused_codes(trainer):
    """``early_resample`` on: every code the first iteration's VQ updates left unused becomes a
    distinct encoder output of a recent observation, the used ones stay, usage is reset; off:
    the VQ state comes back bitwise unchanged."""
    from cqm_jax.trainer import hparams_from_config

    m = _member_with_full_vq_buffer(trainer)
    used = np.arange(trainer.cfg.num_codes) < 5
    vq = m.vq.replace(usage=jax.numpy.asarray(used, np.float32))
    out = {}
    for flag in (0.0, 1.0):
        hp = hparams_from_config(trainer.cfg.replace(early_resample=flag))
        out[flag] = jax.jit(trainer._early_resample)(m, vq, jax.random.key(2), hp)
    assert_same_state(out[0.0], vq)
    old, new = np.asarray(vq.codebook), np.asarray(out[1.0].codebook)
    np.testing.assert_array_equal(new[used], old[used])
    assert not np.any(np.all(new[~used] == old[~used], axis=1))
    assert len(np.unique(new[~used], axis=0)) == int((~used).sum())
    assert float(np.sum(np.asarray(out[1.0].usage))) == 0.0


def test_vq_resample_every_resamples_within_an_iterations_vq_updates(env, trainer):
    """``vq_resample_every`` R: an iteration's VQ updates resample after every R-th (not after
    the last), so the usage left counts only the updates after the last resample, and the
    codebook differs from R 0's (``test_vqvae`` checks the updates before the first resample
    are R 0's)."""
    from cqm_jax.trainer import hparams_from_config

    n_upd, b = trainer.sizes["vq_updates_per_iter"], trainer.cfg.vq_batch_size
    r = max(1, n_upd // 3)
    assert 0 < r < n_upd, (n_upd, r)
    periodic = make_train(CFG.replace(vq_resample_every=r), env, len(LABELS))
    m = _member_with_full_vq_buffer(trainer)
    hp = hparams_from_config(trainer.cfg)
    key = jax.random.key(3)
    ref, _ = jax.jit(trainer._vq_updates)(m, key, hp)
    new, _ = jax.jit(periodic._vq_updates)(m, key, hp, jax.random.key(4))
    assert float(np.sum(np.asarray(ref.usage))) == n_upd * b
    last = (n_upd - 1) // r * r  # the last resample's update count (none after the last update)
    assert float(np.sum(np.asarray(new.usage))) == (n_upd - last) * b
    assert not np.allclose(np.asarray(new.codebook), np.asarray(ref.codebook))


def test_vq_data_init_draws_the_codebook_from_recent_encodings(trainer):
    """``vq_data_init`` on: every code becomes the encoding of a distinct recent observation
    (after merging their statistics), so a batch of them uses every code; off: the VQ state
    comes back bitwise unchanged."""
    from cqm_jax.trainer import hparams_from_config

    m = _member_with_full_vq_buffer(trainer)
    obs = m.vq_buffer.obs
    out = {}
    for flag in (0.0, 1.0):
        hp = hparams_from_config(trainer.cfg.replace(vq_data_init=flag))
        out[flag] = jax.jit(trainer._vq_data_init)(m, m.vq, jax.random.key(2), hp)
    assert_same_state(out[0.0], m.vq)
    new = out[1.0]
    assert float(new.obs_count) > 0 and not np.allclose(np.asarray(new.obs_var), 1.0)
    z = np.asarray(jax.jit(trainer.vq.encode)(new, m.vq_buffer.obs.reshape(-1, obs.shape[-1])))
    cb = np.asarray(new.codebook)
    assert len(np.unique(cb, axis=0)) == trainer.cfg.num_codes
    assert max(float(np.min(np.abs(z - c).max(1))) for c in cb) < 1e-5  # each an encoding


def test_recent_counts_count_the_codes_of_the_vq_buffer(trainer):
    """``recent_counts`` on (the default): Eq. 5's N(l_i) is the histogram of the codes of
    every filled VQ-buffer row under the current codebook (unfilled episodes ignored); off:
    the visits since the last rebuild."""
    from cqm_jax import curriculum as curr_lib
    from cqm_jax.trainer import hparams_from_config

    m = _member_with_full_vq_buffer(trainer)
    vb = m.vq_buffer
    half = vb.obs.shape[0] // 2
    m = m.replace(vq_buffer=vb.replace(size=jax.numpy.int32(half)))
    visits = np.zeros(trainer.cfg.num_codes, np.float32)
    visits[-1] = 7.0
    m = m.replace(curriculum=curr_lib.CurriculumState(counts=jax.numpy.asarray(visits)))
    fn = jax.jit(trainer._visit_counts)
    on = np.asarray(fn(m, jax.random.key(4), hparams_from_config(trainer.cfg)).counts)
    off = np.asarray(fn(m, jax.random.key(4),
                        hparams_from_config(trainer.cfg.replace(recent_counts=0.0))).counts)
    np.testing.assert_array_equal(off, visits)
    filled = np.asarray(vb.obs[:half]).reshape(-1, vb.obs.shape[-1])
    codes = np.asarray(jax.jit(trainer.vq.quantize)(m.vq, filled)[0])
    np.testing.assert_array_equal(on, np.bincount(codes, minlength=trainer.cfg.num_codes))


def test_kde_repeats_average_independent_kl_estimates(trainer):
    """``kde_repeats`` R: Eq. 6's KL is the mean of R estimates, each from keys split from the
    rebuild's; R = 1 is the single estimate from the rebuild's own keys (as before)."""
    m = _member_with_full_vq_buffer(trainer)
    n, bw = trainer.cfg.kde_samples, 0.2
    kl = jax.jit(lambda ka, kl_, kf, r: trainer.state_kl(m.vq_buffer, ka, kl_, kf, n, bw, r),
                 static_argnums=3)
    keys = jax.random.split(jax.random.key(5), 3)
    one = float(kl(*keys, 1))
    assert np.isfinite(one) and one > 0
    split = [jax.random.split(k, 4) for k in keys]
    singles = [float(kl(split[0][i], split[1][i], split[2][i], 1)) for i in range(4)]
    assert len(set(singles)) == 4  # four different draws
    np.testing.assert_allclose(float(kl(*keys, 4)), np.mean(singles), rtol=1e-5)


def test_alpha_per_goal_takes_the_worst_goals_kl(trainer):
    """``alpha_per_goal``: in Point3WayMaze, with recent observations in the discs of two of the
    three final goals, the KL is the largest of the three goals' own KLs (the uncovered goal's,
    far above the one KL over all examples, which it equals with the switch off); with one
    final goal (the tiny PointNMaze) the switch changes nothing."""
    from cqm_jax import curriculum as curr_lib
    from cqm_jax.trainer import VQBufferState

    env3 = envs_mjx.make("Point3WayMaze")
    t3 = make_train(CFG.replace(env="Point3WayMaze"), env3, 1)  # binds only; nothing compiles
    goals = np.asarray(env3.final_goals, np.float32)
    n, bw, h1 = CFG.kde_samples, 0.2, env3.horizon + 1
    rng = np.random.default_rng(0)
    obs = rng.normal(0.0, 0.3, (8, h1, goals.shape[1])).astype(np.float32)
    r = env3.goal_radius * np.sqrt(rng.uniform(size=(8, h1)))
    phi = rng.uniform(-np.pi, np.pi, (8, h1))
    obs[..., :2] = goals[np.arange(8) % 2][:, None, :2] + np.stack(
        [r * np.cos(phi), r * np.sin(phi)], -1)  # goals 0 and 1 covered, goal 2 not
    vb = VQBufferState(obs=jax.numpy.asarray(obs), insert_pos=jax.numpy.int32(0),
                       size=jax.numpy.int32(8))
    keys = jax.random.split(jax.random.key(6), 3)
    kl = jax.jit(lambda ka, kl_, kf, on: t3.state_kl(vb, ka, kl_, kf, n, bw, 1, on))
    off, on = float(kl(*keys, 0.0)), float(kl(*keys, 1.0))

    achieved = t3._recent_obs(vb, keys[0], n)
    final = env3.final_goal_samples(keys[2], n, like=t3._recent_obs(vb, keys[1], n))
    nearest = np.argmin(np.sum((np.asarray(final)[:, None, :2] - goals[None, :, :2]) ** 2, -1), 1)
    per_goal = [float(curr_lib.kde_kl(final[nearest == g], achieved, bw)) for g in range(3)]
    np.testing.assert_allclose(off, float(curr_lib.kde_kl(final, achieved, bw)), rtol=1e-4)
    np.testing.assert_allclose(on, max(per_goal), rtol=1e-4)
    assert int(np.argmax(per_goal)) == 2 and max(per_goal[:2]) < 21.0  # beta + kappa KL <= 1
    assert on > off + 10.0

    m = _member_with_full_vq_buffer(trainer)  # one final goal: the switch is a no-op
    one = jax.jit(lambda ka, kl_, kf, on: trainer.state_kl(m.vq_buffer, ka, kl_, kf, n, bw, 1, on))
    assert float(one(*keys, 0.0)) == float(one(*keys, 1.0))


def test_eq5_picks_use_the_recent_counts(trainer, run_a, restore):
    """Wiring: with no visits since the rebuild and a VQ buffer holding only one landmark's
    observation, ``_choose_goals`` never picks that landmark with ``recent_counts`` on (its
    eta is ~1 against 1/eps for the others) and picks it as often as the others with it off
    (flat eta)."""
    from cqm_jax import curriculum as curr_lib
    from cqm_jax.trainer import hparams_from_config

    state, _ = restore(run_a[0])
    m = jax.tree.map(lambda x: x[0], state.members)
    m = m.replace(alpha=jax.numpy.float32(0.0),
                  curriculum=curr_lib.init_curriculum(trainer.cfg.num_codes))
    s0 = jax.jit(trainer._reset)(jax.random.key(5))
    no = jax.numpy.bool_(False)
    choose = jax.jit(trainer._choose_goals)
    nodes = np.asarray(m.graph.nodes)

    def picked(mm, hp):  # node index of every curriculum goal over 24 draws (no goal noise)
        out = []
        for i in range(24):
            goals, final = choose(mm, jax.random.key(200 + i), hp, s0.obs, s0.goal, no)
            for gl, f in zip(np.asarray(goals), np.asarray(final)):
                if not f:
                    out.append(int(np.argmin(np.abs(nodes - gl).max(1))))
        return collections.Counter(out)

    hp_off = hparams_from_config(trainer.cfg.replace(recent_counts=0.0, goal_noise=0.0))
    off = picked(m, hp_off)
    assert len(off) >= 2  # a flat eta spreads the picks over the top-k
    # an observation (a buffer row or a decoded code) that quantises to a picked node's code
    obs = np.asarray(m.vq_buffer.obs)
    rows = np.concatenate([obs.reshape(-1, obs.shape[-1]),
                           np.asarray(jax.jit(trainer.vq.decode_codes)(m.vq))])
    row_codes = np.asarray(jax.jit(trainer.vq.quantize)(m.vq, rows)[0])
    node_code = np.asarray(m.graph.node_code)
    node = next(nd for nd, _ in off.most_common() if node_code[nd] in row_codes)
    lm = rows[np.flatnonzero(row_codes == node_code[node])[0]]
    full = m.replace(vq_buffer=m.vq_buffer.replace(obs=jax.numpy.asarray(
        np.broadcast_to(lm, obs.shape).astype(obs.dtype)), size=jax.numpy.int32(obs.shape[0])))
    assert picked(full, hp_off) == off  # off: the buffer does not matter
    on = picked(full, hparams_from_config(trainer.cfg.replace(goal_noise=0.0)))
    assert node not in on and sum(on.values()) == sum(off.values())


def test_sac_init_alpha_sets_the_initial_temperature(env):
    """``sac_init_alpha`` reaches the agent: a fresh SAC state starts at that temperature, per
    member under a sweep."""
    for value in (1.0, 0.1):
        tr = make_train(CFG.replace(agent="sac", sac_init_alpha=value), env, 1)
        log_alpha = tr.agent.init(jax.random.key(0)).log_alpha
        assert log_alpha.shape == ()
        np.testing.assert_allclose(float(log_alpha), math.log(value), rtol=1e-6)
    # traced: a sweep gives each member its own start (train.run passes the member hparams to
    # init); without them every member starts at the config's value; TD3 ignores them
    cfg = CFG.replace(agent="sac", seeds=1, sac_init_alpha=0.5)
    labels, hp = train.members_of(cfg, train.parse_sweeps(["sac-init-alpha=0.1,0.02"]))
    assert labels == ["sac_init_alpha=0.1/seed0", "sac_init_alpha=0.02/seed0"]
    tr = make_train(cfg, env, len(labels))
    init = jax.jit(tr.init)
    np.testing.assert_allclose(np.exp(init(jax.random.key(0), hp).members.agent.log_alpha),
                               [0.1, 0.02], rtol=1e-6)
    np.testing.assert_allclose(np.exp(init(jax.random.key(0)).members.agent.log_alpha),
                               [0.5, 0.5], rtol=1e-6)
    td3 = make_train(cfg.replace(agent="td3"), env, len(labels))
    np.testing.assert_allclose(jax.jit(td3.init)(jax.random.key(0), hp).members.agent.log_alpha,
                               [math.log(0.5)] * 2, rtol=1e-6)
    with pytest.raises(ValueError, match=r"sac_init_alpha.*0\.0"):
        train.members_of(cfg, train.parse_sweeps(["sac_init_alpha=0.1,0"]))


def test_her_redraw_reached_reaches_the_agent_batch_only(env):
    """``her_redraw_reached`` is bound into the loop, which passes it to the agent's batch
    and not to the graph critic's (cqm_jax/buffer.py's module doc)."""
    tr = make_train(CFG.replace(her_redraw_reached=2), env, 1)
    assert tr.baseline.redraw_reached == 2 and make_train(CFG, env, 1).baseline.redraw_reached == 0
    seen = []

    class Spy:  # records the redraw count of each sample_her call of one update step
        def __getattr__(self, name):
            return getattr(tr.buffer, name)

        def sample_her(self, *args, **kwargs):
            seen.append(args[6] if len(args) > 6 else kwargs.get("redraw_reached", 0))
            return tr.buffer.sample_her(*args, **kwargs)

    from cqm_jax.trainer import hparams_from_config
    spied = dataclasses.replace(tr.baseline, buffer=Spy())
    agent_state = tr.agent.init(jax.random.key(0))
    jax.eval_shape(lambda a, b: spied.update_steps(a, b, jax.random.key(1),
                                                   hparams_from_config(tr.cfg), 1, CFG.batch_size),
                   agent_state, tr.buffer.init())
    assert seen == [2, 0], seen


def test_stored_landmarks_are_buffer_observations_of_their_codes(trainer):
    """``stored_landmarks`` on: every graph node is a VQ-buffer observation that quantises
    (under the rebuilt codebook) to the node's code, and graph_start is o_0 itself; off: every
    node is its decoded code psi(e_c), as before."""
    from cqm_jax.trainer import hparams_from_config

    m = _member_with_full_vq_buffer(trainer)
    rebuild = jax.jit(trainer._rebuild)
    hp0 = hparams_from_config(trainer.cfg)
    hp1 = hparams_from_config(trainer.cfg.replace(stored_landmarks=1.0))
    assert float(hp0["stored_landmarks"]) == 0.0
    key = jax.random.key(7)
    off, on = rebuild(m, key, hp0), rebuild(m, key, hp1)
    # the same codebook either way (the switch acts on the landmarks only)
    np.testing.assert_array_equal(np.asarray(off.vq.codebook), np.asarray(on.vq.codebook))
    decoded = np.asarray(jax.jit(trainer.vq.decode_codes)(off.vq))
    rows = np.asarray(m.vq_buffer.obs).reshape(-1, m.vq_buffer.obs.shape[-1])
    row_codes = np.asarray(jax.jit(trainer.vq.quantize)(on.vq, jax.numpy.asarray(rows))[0])
    for g, stored in ((off.graph, False), (on.graph, True)):
        mask, codes = np.asarray(g.node_mask), np.asarray(g.node_code)
        nodes = np.asarray(g.nodes)[mask]
        assert mask.sum() >= 2
        if not stored:
            np.testing.assert_allclose(nodes, decoded[codes[mask]], rtol=1e-6, atol=1e-6)
            continue
        for node, code in zip(nodes, codes[mask]):
            hit = np.flatnonzero(np.all(rows == node, axis=1))
            assert hit.size and np.all(row_codes[hit] == code), code
        # real observations spread like the data; the decoded codes sit closer to the mean
        assert np.abs(nodes).max() > np.abs(decoded[codes[mask]]).max()
    s0 = jax.jit(trainer._reset)(jax.random.key(5))
    start = jax.jit(trainer.graph_start)
    np.testing.assert_array_equal(np.asarray(start(on, hp1, s0.obs)), np.asarray(s0.obs))
    assert not np.allclose(np.asarray(start(off, hp0, s0.obs)), np.asarray(s0.obs))


def test_first_rebuild_waits_for_one_iteration_of_updates(env):
    """A rebuild runs before its iteration's updates, so even when the random phase is one
    iteration (20 random episodes over 32 envs in the presets) the first comes at the end of
    iteration 1, not 0; then every ``graph_every`` iterations. A longer random phase ends
    with the first rebuild, as before."""
    due = lambda cfg: [bool(make_train(cfg, env, 1).rebuild_due(jax.numpy.int32(i)))
                       for i in range(6)]
    one = CFG.replace(graph_every=1, random_episodes=CFG.num_envs)  # random phase: iteration 0
    assert due(one) == [False, True, True, True, True, True]
    assert due(one.replace(graph_every=2)) == [False, True, False, True, False, True]
    three = one.replace(random_episodes=3 * CFG.num_envs)  # iterations 0-2 at random
    assert due(three) == [False, False, True, True, True, True]


def test_vq_buffer_keeps_the_last_episodes_when_an_iteration_has_more(trainer):
    """An iteration with more episodes than the VQ buffer holds (AntUMaze: 32 into 28) writes
    its last ones, each slot once, in order."""
    import dataclasses as dc
    from cqm_jax.baseline import Rollout

    m = _member_with_full_vq_buffer(trainer)
    n_vq, h1, d = m.vq_buffer.obs.shape
    n = n_vq + 3
    obs = np.arange(n, dtype=np.float32)[:, None, None] * np.ones((1, h1, d), np.float32)
    a = trainer.env.action_size
    ro = Rollout(obs=jax.numpy.asarray(obs), actions=jax.numpy.zeros((n, h1 - 1, a)),
                 goals=jax.numpy.zeros((n, h1 - 1, d)), task_goal=jax.numpy.zeros((n, d)),
                 reached=jax.numpy.zeros((n, h1 - 1), bool), goal_carry=None)
    m = m.replace(vq_buffer=dc.replace(m.vq_buffer, insert_pos=jax.numpy.int32(2)))
    out = jax.jit(trainer._store)(m, ro).vq_buffer
    got = np.asarray(out.obs)[:, 0, 0]
    np.testing.assert_array_equal(np.roll(got, -2), np.arange(3, n, dtype=np.float32))
    assert int(out.size) == n_vq and int(out.insert_pos) == 2


def test_stored_goal_task_stores_the_episode_goal_conditioned_the_acted_one(trainer, env):
    """``stored_goal``: "auto" on a state env stores the goal acted on at each step (the
    rollout's ``goals``, waypoints included); "task" stores the episode's task goal at every
    step, as the image buffer does."""
    from cqm_jax.baseline import Rollout

    m = _member_with_full_vq_buffer(trainer)
    n, h, d = 3, env.horizon, m.buffer.obs.shape[-1]
    acted = jax.random.normal(jax.random.key(2), (n, h, d))
    task = jax.random.normal(jax.random.key(3), (n, d))
    ro = Rollout(obs=jax.random.normal(jax.random.key(4), (n, h + 1, d)),
                 actions=jax.numpy.zeros((n, h, env.action_size)), goals=acted,
                 task_goal=task, reached=jax.numpy.zeros((n, h), bool), goal_carry=None)
    assert trainer.cfg.stored_goal == "auto"
    pos = int(m.buffer.insert_pos)
    got = np.asarray(jax.jit(trainer._store)(m, ro).buffer.goals)[pos:pos + n]
    np.testing.assert_allclose(got, np.asarray(acted), rtol=1e-6)
    task_trainer = make_train(CFG.replace(stored_goal="task"), env, 1)
    got = np.asarray(jax.jit(task_trainer._store)(m, ro).buffer.goals)[pos:pos + n]
    np.testing.assert_allclose(got, np.broadcast_to(np.asarray(task)[:, None], (n, h, d)),
                               rtol=1e-6)


def test_plans_and_eq5_start_from_the_start_landmark(trainer, run_a, restore):
    """``start_landmark`` on (the default): the planner and Eq. 5's geodesics take
    psi(phi(o_0)) as the start, i.e. exactly what they return off when handed psi(phi(o_0));
    off, o_0 itself."""
    from cqm_jax.trainer import hparams_from_config

    state, _ = restore(run_a[0])
    m = jax.tree.map(lambda x: x[0], state.members)
    assert bool(np.any(np.asarray(m.graph.node_mask)))  # a built graph
    s0 = jax.jit(trainer._reset)(jax.random.key(5))
    hp1 = hparams_from_config(trainer.cfg)
    hp0 = hparams_from_config(trainer.cfg.replace(start_landmark=0.0))
    assert float(hp1["start_landmark"]) == 1.0
    start = jax.jit(trainer.graph_start)(m, hp1, s0.obs)
    np.testing.assert_allclose(np.asarray(start),
                               np.asarray(jax.jit(trainer.vq.reconstruct)(m.vq, s0.obs)))
    assert not np.allclose(np.asarray(start), np.asarray(s0.obs))
    np.testing.assert_array_equal(np.asarray(jax.jit(trainer.graph_start)(m, hp0, s0.obs)),
                                  np.asarray(s0.obs))
    plan = jax.jit(trainer._plan)
    assert_same_state(plan(m, hp1, s0.obs, s0.goal), plan(m, hp0, start, s0.goal))
    with pytest.raises(AssertionError):  # and it matters: from o_0 the plans differ
        assert_same_state(plan(m, hp1, s0.obs, s0.goal), plan(m, hp0, s0.obs, s0.goal))
    choose = jax.jit(trainer._choose_goals)
    m0 = m.replace(alpha=jax.numpy.float32(0.0))  # curriculum goals only (Eq. 5 picks)
    no = jax.numpy.bool_(False)
    differ = 0
    for i in range(16):
        k = jax.random.key(100 + i)
        g1 = choose(m0, k, hp1, s0.obs, s0.goal, no)
        assert_same_state(g1, choose(m0, k, hp0, start, s0.goal, no))
        differ += not np.array_equal(np.asarray(g1[0]),
                                     np.asarray(choose(m0, k, hp0, s0.obs, s0.goal, no)[0]))
    assert differ > 0  # the geodesics from o_0 pick other landmarks for some draws


def test_graph_hop_cost_reaches_the_rebuild_the_plans_and_eq5(trainer, run_a, restore,
                                                                monkeypatch):
    """``graph_hop_cost`` (traced) is what the rebuild's Floyd-Warshall, the plans and Eq. 5's
    geodesics from the start add to each edge: the rebuilt graph's geodesics are shortest paths
    over ``edge_dist + hop`` (the edges themselves do not move), and an untruncated plan's
    length is its budgets' sum plus hop per entry."""
    from cqm_jax import graph as graph_lib
    from cqm_jax.trainer import hparams_from_config

    state, _ = restore(run_a[0])
    m = jax.tree.map(lambda x: x[0], state.members)
    s0 = jax.jit(trainer._reset)(jax.random.key(7))
    seen = {}
    for name in ("build_graph", "geodesic_from_start", "plan_path"):
        def spy(*a, _f=getattr(graph_lib, name), _n=name, **kw):
            bound = inspect.signature(_f).bind(*a, **kw)
            seen.setdefault(_n, []).append(bound.arguments.get("hop_cost", 0.0))
            return _f(*a, **kw)
        monkeypatch.setattr(graph_lib, name, spy)
    rebuild, plan = jax.jit(trainer._rebuild), jax.jit(trainer._plan)
    out = {}
    for hop in (0.0, 1.0):
        hp = hparams_from_config(trainer.cfg.replace(graph_hop_cost=hop))
        g = rebuild(m, jax.random.key(3), hp).graph
        out[hop] = g, plan(m.replace(graph=g), hp, s0.obs, s0.goal)
    (g0, p0), (g1, p1) = out[0.0], out[1.0]
    np.testing.assert_array_equal(np.asarray(g1.edge_dist), np.asarray(g0.edge_dist))
    nm = np.asarray(g1.node_mask)
    ed = np.asarray(g1.edge_dist)[np.ix_(nm, nm)]
    ref = shortest_path(np.where(np.isfinite(ed), ed + 1.0, 0.0), directed=True)
    np.testing.assert_allclose(np.asarray(g1.geodesic)[np.ix_(nm, nm)], ref, rtol=1e-4, atol=1e-4)
    assert not np.allclose(np.asarray(g0.geodesic)[np.ix_(nm, nm)], ref)  # and it matters
    w = trainer.cfg.max_waypoints
    for hop, p in ((0.0, p0), (1.0, p1)):
        count, budgets = np.asarray(p.count), np.asarray(p.budgets)
        whole = count < w
        assert whole.any()
        used = np.arange(w)[None] < count[:, None]
        np.testing.assert_allclose(np.asarray(p.geodesic_length)[whole],
                                   ((budgets * used).sum(1) + hop * count)[whole],
                                   rtol=1e-4, atol=1e-4)
    # Eq. 5 (traced through jit above; here eagerly, so the spies see the values)
    hp = hparams_from_config(trainer.cfg.replace(graph_hop_cost=0.75))
    seen.clear()
    trainer._choose_goals(m, jax.random.key(1), hp, s0.obs, s0.goal, jax.numpy.bool_(False))
    trainer._plan(m, hp, s0.obs, s0.goal)
    trainer._rebuild(m, jax.random.key(3), hp)
    assert sorted(seen) == ["build_graph", "geodesic_from_start", "plan_path"]
    assert all(float(h) == 0.75 for hs in seen.values() for h in hs)


def test_landmark_min_separation_reaches_the_rebuild(trainer, run_a, restore, monkeypatch):
    """``landmark_min_separation`` (static) is the rebuild's farthest-point stop: negative (the
    default) keeps every decoded code as a node (up to the capacity), whatever the critic
    reads; 0 or more reaches ``build_graph`` as given."""
    from cqm_jax import graph as graph_lib
    from cqm_jax.trainer import hparams_from_config

    state, _ = restore(run_a[0])
    m = jax.tree.map(lambda x: x[0], state.members)
    seen = []

    def spy(*a, _f=graph_lib.build_graph, **kw):
        seen.append(inspect.signature(_f).bind(*a, **kw).arguments.get("min_separation"))
        return _f(*a, **kw)

    monkeypatch.setattr(graph_lib, "build_graph", spy)
    hp = hparams_from_config(trainer.cfg)
    keep_all = trainer
    assert keep_all.cfg.landmark_min_separation == -1.0
    g = jax.jit(keep_all._rebuild)(m, jax.random.key(3), hp).graph
    assert seen == [-1.0]
    assert int(g.node_mask.sum()) == keep_all.max_nodes
    # the metric graph_geodesic_max: the largest finite geodesic among the nodes
    from cqm_jax.trainer import _max_finite_geodesic
    nm = np.asarray(g.node_mask)
    geo = np.asarray(g.geodesic)[np.ix_(nm, nm)]
    assert float(_max_finite_geodesic(g)) == pytest.approx(float(np.max(geo[np.isfinite(geo)])))
    stop = dataclasses.replace(trainer, cfg=trainer.cfg.replace(landmark_min_separation=0.0))
    jax.eval_shape(stop._rebuild, m, jax.random.key(3), hp)  # traced, not compiled
    assert seen == [-1.0, 0.0]


def test_waypoint_test_uses_waypoint_radius_not_success_radius():
    """SPEC step 3: waypoints count as reached within 0.5 in x-y, also in the ant mazes whose
    success radius is 1.0 (until session 5 the trainer used the env's success test)."""
    from cqm_jax.trainer import hparams_from_config

    cfg = config_lib.load_preset("AntUMaze")
    env = envs_mjx.make(cfg.env)
    tr = make_train(cfg, env)  # builds only: nothing here compiles a chunk
    o = np.zeros((3, env.observation_size), np.float32)
    w = o.copy()
    w[:, 0] = [0.4, 0.7, 1.2]
    hp = hparams_from_config(cfg)
    assert env.goal_radius == 1.0 and cfg.waypoint_radius == 0.5
    np.testing.assert_array_equal(np.asarray(tr.waypoint_reached(o, w, hp)), [True, False, False])
    np.testing.assert_array_equal(np.asarray(env.goal_reached(o, w)), [True, True, False])
    hp["waypoint_radius"] = jax.numpy.float32(1.0)  # traced: a sweep may change it
    np.testing.assert_array_equal(np.asarray(tr.waypoint_reached(o, w, hp)), [True, True, False])


def test_ablation_switches_read_and_validated():
    """The four switches are traced floats: YAML/CLI true/false/yes/no/on/off and 0/1 read as
    1.0/0.0, anything else is refused naming the field and the value."""
    assert set(config_lib.SWITCHES) <= set(config_lib.TRACED)
    for f in config_lib.SWITCHES:
        assert getattr(config_lib.Config(), f) == 1.0
        for v, want in (("true", 1.0), ("False", 0.0), ("off", 0.0), ("1", 1.0), ("0", 0.0),
                        (True, 1.0), (False, 0.0), (0, 0.0), (1.0, 1.0)):
            cfg = config_lib.from_dict({f: v})
            assert getattr(cfg, f) == want and isinstance(getattr(cfg, f), float), (f, v)
            config_lib.validate(cfg)
        with pytest.raises(ValueError, match=f"{f}: cannot read 'maybe'"):
            config_lib.from_dict({f: "maybe"})
        for bad in (0.5, 2, -1):
            with pytest.raises(ValueError, match=rf"{f}: must be 0 or 1.*got {float(bad)}"):
                config_lib.validate(config_lib.from_dict({f: bad}))
    # the Python API may still pass bools
    config_lib.validate(config_lib.Config().replace(curriculum=False))
    from cqm_jax.trainer import hparams_from_config
    hp = hparams_from_config(config_lib.Config().replace(planning=False))
    assert hp["planning"].dtype == np.float32 and float(hp["planning"]) == 0.0
    assert float(hp["curriculum"]) == 1.0


def test_sac_temperature_may_be_fixed_but_not_negative():
    """sac_alpha_lr 0 keeps SAC's temperature at sac_init_alpha (the agent's Adam step scales by
    it); a negative rate, or a zero learning rate elsewhere, is refused naming the field."""
    config_lib.validate(config_lib.from_dict({"agent": "sac", "sac_alpha_lr": 0}))
    with pytest.raises(ValueError, match=r"sac_alpha_lr: must be >= 0.*-0\.001"):
        config_lib.validate(config_lib.from_dict({"agent": "sac", "sac_alpha_lr": -1e-3}))
    with pytest.raises(ValueError, match=r"actor_lr: must be positive.*0\.0"):
        config_lib.validate(config_lib.from_dict({"actor_lr": 0}))


def test_sac_target_entropy_below_log_2_reaches_the_agent_hparams():
    """sac_target_entropy (per action dimension): any finite value below log 2 (the uniform's
    on [-1, 1]) is accepted and reaches the agent as ``target_entropy``; others are refused."""
    cfg = config_lib.from_dict({"agent": "sac", "sac_target_entropy": -0.25})
    config_lib.validate(cfg)
    from cqm_jax.trainer import hparams_from_config
    assert float(hparams_from_config(cfg)["target_entropy"]) == -0.25
    for bad in (0.7, float("nan")):
        with pytest.raises(ValueError, match=r"sac_target_entropy: must be finite and below"):
            config_lib.validate(config_lib.from_dict({"sac_target_entropy": bad}))


def test_members_of_ablations_labels_and_values():
    labels, hp = train.members_of(CFG, {}, ablations=True)
    groups = ["full", "no_curriculum", "no_graph", "no_planning", "no_goal_convergence"]
    assert labels == [f"{g}/seed{s}" for g in groups for s in range(2)]
    off = {"no_curriculum": "curriculum", "no_graph": "use_graph", "no_planning": "planning",
           "no_goal_convergence": "goal_convergence"}
    for f in config_lib.SWITCHES:
        want = [0.0 if off.get(lab.split("/")[0]) == f else 1.0 for lab in labels]
        np.testing.assert_array_equal(hp[f], want, err_msg=f)
    np.testing.assert_allclose(hp["critic_lr"], CFG.critic_lr)
    # crossed with a sweep (ablation group, then sweep point, then seed)
    labels, hp = train.members_of(CFG.replace(seeds=1), {"critic_lr": [3e-4, 1e-3]}, True)
    assert labels == [f"{g}/critic_lr={v}/seed0" for g in groups for v in ("0.0003", "0.001")]
    np.testing.assert_allclose(hp["critic_lr"], [3e-4, 1e-3] * 5)
    np.testing.assert_array_equal(hp["use_graph"], [1, 1, 1, 1, 0, 0, 1, 1, 1, 1])
    assert {k: v.shape for k, v in hp.items()} == {k: (10,) for k in hp}
    # a sweep over a switch without --ablations; switch sweeps read true/false too
    assert train.parse_sweeps(["goal-convergence=false,1"]) == {"goal_convergence": [0.0, 1.0]}
    labels, hp = train.members_of(CFG, {"goal_convergence": [0.0, 1.0]})
    assert labels == ["goal_convergence=0/seed0", "goal_convergence=0/seed1",
                      "goal_convergence=1/seed0", "goal_convergence=1/seed1"]
    np.testing.assert_array_equal(hp["goal_convergence"], [0, 0, 1, 1])
    # refused: sweeping a switch --ablations sets, a base with a switch off, a non-0/1 sweep value
    with pytest.raises(ValueError, match=r"--ablations.*\['planning'\]"):
        train.members_of(CFG, {"planning": [0.0, 1.0]}, ablations=True)
    with pytest.raises(ValueError, match=r"use_graph: --ablations needs the full method.*0\.0"):
        train.members_of(CFG.replace(use_graph=0.0), {}, ablations=True)
    with pytest.raises(ValueError, match=r"curriculum: must be 0 or 1.*0\.5"):
        train.members_of(CFG, train.parse_sweeps(["curriculum=0.5,1"]))


def test_main_ablations_reach_run_and_resume_restores_them(tmp_path, monkeypatch):
    """``--ablations`` reaches ``run`` (which saves it in config.json); ``--resume`` reads it."""
    seen = []
    monkeypatch.setattr(train, "run", lambda cfg, run_dir, sweeps, **kw: seen.append(
        (cfg, sweeps, kw["ablations"])) or {"interrupted": False})
    run_dir = str(tmp_path / "run")
    argv = ["--preset", "tiny", "--ablations", "--sweep", "critic_lr=1e-3,3e-4", "--run-dir",
            run_dir, "--no-progress"]
    assert train.main(argv) == 0
    assert seen[-1] == (config_lib.load_preset("tiny"), {"critic_lr": [1e-3, 3e-4]}, True)
    os.makedirs(run_dir)
    ckpt.write_json_atomic(os.path.join(run_dir, "config.json"),
                           {"config": dataclasses.asdict(CFG), "sweeps": {"critic_lr": [1e-3]},
                            "ablations": True, "members": []})
    assert train.main(["--resume", run_dir, "--no-progress"]) == 0
    assert seen[-1] == (CFG, {"critic_lr": [1e-3]}, True)
    # a run dir written before --ablations existed resumes without them
    saved = {"config": {**dataclasses.asdict(CFG), "planning": False}, "sweeps": {}, "members": []}
    ckpt.write_json_atomic(os.path.join(run_dir, "config.json"), saved)
    assert train.main(["--resume", run_dir, "--no-progress"]) == 0
    assert seen[-1] == (CFG.replace(planning=0.0), {}, False)


# ---- 6. validation -----------------------------------------------------------------------------
@pytest.fixture
def no_build(monkeypatch):
    """Fail loudly if anything gets as far as building (and so compiling) a trainer."""
    def boom(*a, **k):
        raise AssertionError("reached make_train: validation came too late")
    monkeypatch.setattr(train, "make_train", boom)


BAD = [  # (override, field, value as it must appear in the message)
    (dict(num_envs=-3), "num_envs", "-3"),
    (dict(batch_size=0), "batch_size", "0"),
    (dict(env_steps=-10), "env_steps", "-10"),
    (dict(her_redraw_reached=-2), "her_redraw_reached", "-2"),
    (dict(stored_goal="waypoint"), "stored_goal", "waypoint"),
    (dict(hidden=(16, -4)), "hidden", "-4"),
    (dict(env="NoSuchMaze"), "env", "NoSuchMaze"),
    (dict(batch_size=4000), "batch_size", "4000"),  # > buffer_size 3000
    (dict(buffer_size=200), "buffer_size", "200"),  # < num_envs * horizon = 2 * 150
    (dict(vq_buffer_size=100), "vq_buffer_size", "100"),  # < horizon 150
    (dict(kde_samples=5000), "kde_samples", "5000"),
    (dict(kde_repeats=0), "kde_repeats", "0"),
    (dict(conv_dtype="bfloat16"), "conv_dtype", "bfloat16"),  # a state env has no convolutions
    (dict(image_shift=2), "image_shift", "2"),  # nor images to shift
    (dict(image_shift=-1), "image_shift", "-1"),
    (dict(goal_heading="random"), "goal_heading", "random"),  # nor goal images to turn
    (dict(goal_heading="north"), "goal_heading", "north"),
    (dict(camera_height=4.0), "camera_height", "4.0"),  # a state env has no camera to pose
    (dict(camera_tilt_deg=60.0), "camera_tilt_deg", "60.0"),
    (dict(camera_fov_deg=120.0), "camera_fov_deg", "120.0"),
    (dict(camera_height=-1.0), "camera_height", "-1.0"),
    (dict(camera_mode="track"), "camera_mode", "track"),
    (dict(camera_mode="orbit"), "camera_mode", "orbit"),
    (dict(conv_impl="matmul"), "conv_impl", "matmul"),  # a state env has no convolutions
    (dict(sac_init_alpha=0.0), "sac_init_alpha", "0.0"),
    (dict(max_waypoints=1), "max_waypoints", "1"),
    (dict(agent="ppo"), "agent", "ppo"),
    (dict(gamma=1.5), "gamma", "1.5"),
    (dict(tau=2.0), "tau", "2.0"),
    (dict(critic_lr=-0.001), "critic_lr", "-0.001"),
    (dict(top_k=50), "top_k", "50"),
    (dict(planning=0.5), "planning", "0.5"),
    (dict(curriculum=2.0), "curriculum", "2.0"),
    (dict(update_schedule="fast"), "update_schedule", "fast"),
    (dict(fuse_critics="yes"), "fuse_critics", "yes"),
    (dict(early_resample=2.0), "early_resample", "2.0"),
    (dict(vq_resample_every=-5), "vq_resample_every", "-5"),
    (dict(vq_data_init=-1.0), "vq_data_init", "-1.0"),
    (dict(start_landmark=1.5), "start_landmark", "1.5"),
    (dict(stored_landmarks=2.0), "stored_landmarks", "2.0"),
    (dict(stored_landmarks=1.0, landmarks="replay"), "stored_landmarks", "1.0"),
    (dict(norm_from_rollouts=-1.0), "norm_from_rollouts", "-1.0"),
    (dict(graph_reach_terminal=1.5), "graph_reach_terminal", "1.5"),
    (dict(graph_random_goals=1.2), "graph_random_goals", "1.2"),
    (dict(agent_reach_terminal=-0.5), "agent_reach_terminal", "-0.5"),
    (dict(alpha_per_goal=1.5), "alpha_per_goal", "1.5"),
    (dict(explore_after_reach=1.5), "explore_after_reach", "1.5"),
    (dict(recent_counts=-0.5), "recent_counts", "-0.5"),
    (dict(matmul_precision="fp8"), "matmul_precision", "fp8"),
    (dict(activation_dtype="float16"), "activation_dtype", "float16"),
    (dict(waypoint_radius=0.0), "waypoint_radius", "0.0"),
    (dict(graph_hop_cost=-1.0), "graph_hop_cost", "-1.0"),
    (dict(graph_hop_cost=float("inf")), "graph_hop_cost", "inf"),
    (dict(landmark_min_separation=float("nan")), "landmark_min_separation", "nan"),
    (dict(matmul_precision="tf32"), "matmul_precision", "tf32"),  # the tests run on a CPU
]


def _dot_precisions(jaxpr):
    """The ``precision`` of every dot_general / conv in a jaxpr and all its sub-jaxprs."""
    return [str(e.params["precision"]) for e in eqns(jaxpr)
            if e.primitive.name in ("dot_general", "conv_general_dilated")]


def test_matmul_precision_reaches_every_matmul_of_a_chunk(trainer):
    """``matmul_precision: bf16`` (``tf32``): every matmul traced in a training chunk (agent,
    graph critic, VQ-VAE, distances) carries XLA's BF16_BF16_F32 (TF32_TF32_F32) algorithm,
    except the KDE's and the VQ-VAE's nearest-code distances, which ask for HIGHEST themselves;
    the default leaves them to JAX."""
    from cqm_jax.trainer import hparams_from_config

    state = jax.eval_shape(trainer.init, jax.random.key(0))
    hp = {k: jax.numpy.broadcast_to(v, (trainer.n_members,))
          for k, v in hparams_from_config(trainer.cfg).items()}
    found, jaxprs = {}, {}
    for name in ("default", "bf16", "tf32"):  # tf32 is only traced here: CPUs cannot run it
        tr = dataclasses.replace(trainer, cfg=trainer.cfg.replace(matmul_precision=name))
        jaxprs[name] = jax.make_jaxpr(tr.train_chunk)(state, hp)
        found[name] = collections.Counter(_dot_precisions(jaxprs[name]))
    kde = {p for p in found["default"] if "HIGHEST" in p}
    assert kde and sum(found["default"].values()) > 50, found["default"]
    # among the HIGHEST ones, the nearest-code distances: (B, D) x (D, K codes)
    codes = (trainer.cfg.code_dim, trainer.cfg.num_codes)
    nearest = [e for e in eqns(jaxprs["default"])
               if e.primitive.name == "dot_general" and "HIGHEST" in str(e.params["precision"])
               and tuple(e.invars[1].aval.shape[-2:]) == codes]
    assert nearest, "no HIGHEST nearest-code matmul in the chunk"
    assert "BF16_BF16_F32" not in found["default"], found["default"]
    networks = sum(n for p, n in found["default"].items() if p not in kde)
    for name, algo in (("bf16", "BF16_BF16_F32"), ("tf32", "TF32_TF32_F32")):
        assert set(found[name]) == {algo} | kde, found[name]
        assert found[name][algo] == networks, found[name]


def test_activation_dtype_reaches_the_agent_networks_of_a_chunk(trainer, env):
    """``activation_dtype: bfloat16``: some of the training chunk's matmuls (the agent's and
    graph critic's hidden layers, forward and backward) take bfloat16 operands; the
    rest (output layers, VQ-VAE, KDE, distances) keep theirs, and the chunk has the same
    matmuls as with float32."""
    from cqm_jax.trainer import hparams_from_config, make_train

    def dot_dtypes(jaxpr):
        return collections.Counter(tuple(str(v.aval.dtype) for v in e.invars)
                                   for e in eqns(jaxpr) if e.primitive.name == "dot_general")

    state = jax.eval_shape(trainer.init, jax.random.key(0))
    hp = {k: jax.numpy.broadcast_to(v, (trainer.n_members,))
          for k, v in hparams_from_config(trainer.cfg).items()}
    f32 = dot_dtypes(jax.make_jaxpr(trainer.train_chunk)(state, hp))
    tr = make_train(trainer.cfg.replace(activation_dtype="bfloat16"), env, trainer.n_members)
    bf16 = dot_dtypes(jax.make_jaxpr(tr.train_chunk)(state, hp))
    assert not any("bfloat16" in k for k in f32), f32
    n_bf16 = bf16.pop(("bfloat16", "bfloat16"), 0)
    assert n_bf16 > 0, bf16
    assert not any("bfloat16" in k for k in bf16), bf16  # no mixed-dtype matmul
    # the same matmuls: those now in bfloat16 left the float32 bucket, nothing else moved
    f32[("float32", "float32")] -= n_bf16
    assert bf16 == f32, (bf16, f32)


@pytest.mark.parametrize("override,field,value", BAD, ids=[b[1] + "=" + b[2] for b in BAD])
def test_bad_config_refused_before_build(tmp_path, no_build, override, field, value):
    run_dir = tmp_path / "run"
    with pytest.raises(ValueError) as err:
        train.run(CFG.replace(**override), str(run_dir), {}, progress_bar=False)
    msg = str(err.value)
    assert field in msg and value in msg, msg
    assert not run_dir.exists()


def test_time_limit_stops_before_a_chunk_that_would_overrun(tmp_path, no_build):
    """The next chunk is skipped when, at the last chunk's pace, it would end past the limit
    (a 10-minute device call must be left time to return its results); a bad limit is refused
    before anything is built."""
    assert not train.next_chunk_overruns(100.0, 20.0, None)
    assert not train.next_chunk_overruns(100.0, 20.0, 120.0)
    assert train.next_chunk_overruns(100.5, 20.0, 120.0)  # the old rule ran it to ~140 s
    assert train.next_chunk_overruns(130.0, 20.0, 120.0)
    for bad in (0, -5.0, "60", True):
        with pytest.raises(ValueError, match=f"time_limit.*{bad!r}"):
            train.run(CFG, str(tmp_path / "run"), {}, progress_bar=False, time_limit=bad)
    assert not (tmp_path / "run").exists()


def test_unknown_or_unreadable_config_values(tmp_path):
    with pytest.raises(ValueError, match="nmu_envs"):
        config_lib.from_dict({"nmu_envs": 4})
    with pytest.raises(ValueError, match=r"num_envs.*'abc'"):
        config_lib.from_dict({"num_envs": "abc"})
    with pytest.raises(ValueError, match=r"num_envs.*2\.5"):
        config_lib.from_dict({"num_envs": 2.5})
    with pytest.raises(ValueError, match=r"curriculum.*'maybe'"):
        config_lib.from_dict({"curriculum": "maybe"})
    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("env: PointNMaze\nbatchsize: 32\n")
    with pytest.raises(ValueError, match="batchsize"):
        config_lib.load_preset(str(bad_yaml))
    with pytest.raises(ValueError, match="no_such_preset"):
        config_lib.load_preset("no_such_preset")


def test_a_preset_file_may_start_from_another(tmp_path):
    """``base:`` gives every key the file does not set; each shipped variant differs from its
    base in the keys it names only; bad bases are refused naming the field."""
    for env in ("PointSpiralMaze-Viz", "PointNMaze-Viz"):
        base = config_lib.load_preset(env)
        variant = config_lib.load_preset(f"{env}-explore")
        named = set(config_lib.load_yaml(os.path.join(config_lib.CONFIG_DIR,
                                                      f"{env}-explore.yaml"))) - {"base"}
        differ = {f for f in config_lib.FIELDS if getattr(base, f) != getattr(variant, f)}
        assert differ == named and variant.explore_after_reach == 1.0 and variant.top_k == 5
        assert variant.env == env and variant.num_codes == base.num_codes
        assert variant.vq_resample_every == 100
    (tmp_path / "a.yaml").write_text("base: tiny\nseeds: 3\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\ncritic_lr: 0.5\n")  # relative to b.yaml
    assert config_lib.load_preset(str(tmp_path / "b.yaml")) == \
        config_lib.load_preset("tiny").replace(seeds=3, critic_lr=0.5)
    for text, match in (("base: no_such_preset\n", "base: unknown preset.*no_such_preset"),
                        ("base: missing.yaml\n", "base: .*missing.yaml"),
                        ("base: 3\n", "base: .*got 3"),
                        ("base: loop.yaml\n", "base: .*loops back")):
        (tmp_path / "loop.yaml").write_text(text)
        with pytest.raises(ValueError, match=match):
            config_lib.load_preset(str(tmp_path / "loop.yaml"))
    (tmp_path / "c.yaml").write_text("base: tiny\nbatchsize: 4\n")
    with pytest.raises(ValueError, match="batchsize"):
        config_lib.load_preset(str(tmp_path / "c.yaml"))


@pytest.mark.parametrize("preset, run", [
    ("PointNMaze-Viz-explore", "pointnmaze_viz_h100_session52_seed1_explore1_resample"),
    ("PointSpiralMaze-Viz-explore", "pointspiralmaze_viz_h200_session51_seed2_explore1_keepall")])
def test_a_shipped_variant_is_the_config_of_the_runs_it_cites(preset, run):
    """The committed runs behind a variant ran with flags on top of the base preset; the
    variant must give every field those runs had, the seed aside (an edit to either side of the
    recipe shows here)."""
    path = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "results", run,
                        "config.json")
    with open(path) as f:
        ran = config_lib.from_dict(json.load(f)["config"])
    variant = config_lib.load_preset(preset)
    assert variant.replace(seed=ran.seed) == ran


def test_bad_sweeps_refused():
    with pytest.raises(ValueError, match="'num_envs' is not a traced"):
        train.parse_sweeps(["num_envs=2,4"])
    with pytest.raises(ValueError, match="'nope' is not a traced"):
        train.parse_sweeps(["nope=1"])
    with pytest.raises(ValueError, match=r"critic_lr.*'a,b'"):
        train.parse_sweeps(["critic_lr=a,b"])
    with pytest.raises(ValueError, match="critic_lr: no values"):
        train.parse_sweeps(["critic_lr="])
    assert train.parse_sweeps(["critic-lr=1e-3,3e-4"]) == {"critic_lr": [1e-3, 3e-4]}
    with pytest.raises(ValueError, match=r"critic_lr.*-1\.0"):  # each point validated like a flag
        train.members_of(CFG, {"critic_lr": [1e-3, -1.0]})


def test_main_refuses_a_run_dir_that_holds_a_run(tmp_path, monkeypatch, capsys):
    # a new run there would overwrite the old one's metrics and checkpoints (session 46 lost a
    # CPU run's metrics so, passing --run-dir where --resume was meant)
    def boom(*a, **k):
        raise AssertionError("main reached run()")
    monkeypatch.setattr(train, "run", boom)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "metrics.jsonl").write_text('{"env_steps": 4000}\n')
    assert train.main(["--preset", "tiny", "--run-dir", str(run_dir), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--run-dir" in err and str(run_dir) in err and "--resume" in err, err
    assert (run_dir / "metrics.jsonl").read_text() == '{"env_steps": 4000}\n'
    # an empty directory is fine
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(AssertionError, match="main reached run"):
        train.main(["--preset", "tiny", "--run-dir", str(empty), "--no-progress"])


@pytest.mark.parametrize("argv,needle", [
    (["--num-envs", "-3"], "num_envs"),
    (["--num-envs", "abc"], "'abc'"),
    (["--preset", "tiny", "--batch-size", "4000"], "4000"),
    (["--preset", "tiny", "--buffer-size", "200"], "200"),
    (["--env", "NoSuchMaze"], "NoSuchMaze"),
    (["--sweep", "nope=1,2"], "nope"),
    (["--preset", "no_such_preset"], "no_such_preset"),
    (["--planning", "maybe"], "'maybe'"),
    (["--use-graph", "0.5"], "use_graph"),
    (["--ablations", "--sweep", "planning=0,1"], "planning"),
    (["--ablations", "--curriculum", "false"], "curriculum"),
])
def test_main_bad_flag_returns_2(tmp_path, monkeypatch, capsys, argv, needle):
    def boom(*a, **k):
        raise AssertionError("main reached run()")
    monkeypatch.setattr(train, "run", boom)
    run_dir = tmp_path / "run"
    assert train.main(argv + ["--run-dir", str(run_dir), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err, err
    if argv[:2] == ["--num-envs", "-3"]:
        assert "-3" in err
    assert not run_dir.exists()


def test_main_unknown_flag_is_an_error(monkeypatch, capsys):
    """No prefix matching: ``--num-env`` is not taken for ``--num-envs`` (nor ``--noise`` for
    ``--noise-clip``): a typo is an error, never another field."""
    monkeypatch.setattr(train, "run", lambda *a, **k: pytest.fail("main reached run()"))
    with pytest.raises(SystemExit) as e:
        train.main(["--num-env", "4"])
    assert e.value.code == 2
    assert "--num-env" in capsys.readouterr().err


# ---- 7. checkpoints ----------------------------------------------------------------------------
@pytest.fixture
def run_copy(tmp_path, run_a):
    dst = str(tmp_path / "copy")
    shutil.copytree(run_a[0], dst)
    return dst


def test_resume_extends_the_budget_with_env_steps(run_copy, run_a, restore, capsys):
    """``--resume DIR --env-steps N``: a run whose one-chunk budget is spent goes on to N env
    steps and ends exactly where the run made with N from the start ends (``run_a``);
    config.json keeps the new budget. Other config flags, or fewer env steps than the
    checkpoint holds, are refused before anything is restored."""
    per_chunk = CFG.iters_per_chunk * config_lib.derived(CFG, envs_mjx.make(CFG.env).horizon)[
        "steps_per_iter"]
    assert CFG.env_steps == 2 * per_chunk  # the reference is two chunks
    shutil.rmtree(os.path.join(run_copy, "checkpoints", "2"))  # a run that ended at chunk 1
    with open(os.path.join(run_copy, "config.json")) as f:
        saved = json.load(f)
    saved["config"]["env_steps"] = per_chunk
    ckpt.write_json_atomic(os.path.join(run_copy, "config.json"), saved)
    ap = train.build_parser()
    args = lambda *extra: ap.parse_args(["--resume", run_copy, *extra])

    with pytest.raises(ValueError, match=r"only --env-steps .* got --cutoff, --sweep"):
        train.resume_config(args("--cutoff", "9", "--sweep", "critic_lr=1e-3"))
    with pytest.raises(ValueError, match=rf"env_steps: .* already holds {per_chunk:,} env steps"
                                         r".* got 1\b"):
        train.resume_config(args("--env-steps", "1"))
    with pytest.raises(ValueError, match=r"env_steps: must be"):
        train.resume_config(args("--env-steps", "-5"))
    assert train.resume_config(args())[0].env_steps == per_chunk  # unchanged
    assert train.resume_config(args("--env-steps", str(per_chunk)))[0].env_steps == \
        per_chunk
    assert "resume: env_steps" not in capsys.readouterr().out  # the same budget: nothing written
    cfg, sweeps, ablations = train.resume_config(args("--env-steps", str(CFG.env_steps)))
    assert (cfg, sweeps, ablations) == (CFG, {}, False)
    assert f"env_steps {per_chunk:,} -> {CFG.env_steps:,}" in capsys.readouterr().out
    assert train.load_run_config(run_copy)[0] == CFG  # written back

    summary = train.run(cfg, run_copy, sweeps, resume=True, progress_bar=False)
    assert summary["chunks_done"] == 1 and summary["env_steps"] == run_a[1]["env_steps"]
    assert metrics_lines(run_copy) == metrics_lines(run_a[0])
    assert_same_state(restore(run_copy)[0], restore(run_a[0])[0])


def test_run_config_before_a_field_keeps_the_value_it_ran_at(run_copy):
    """A config.json written before ``landmark_min_separation`` existed ran at 0 (the stop at
    TemporalDist 0), now that the default is -1: resuming or reopening it reads 0; a
    config.json that names the field keeps its own value."""
    assert config_lib.Config().landmark_min_separation == -1.0
    path = os.path.join(run_copy, "config.json")
    with open(path) as f:
        saved = json.load(f)
    assert train.load_run_config(run_copy)[0].landmark_min_separation == \
        saved["config"]["landmark_min_separation"]
    del saved["config"]["landmark_min_separation"]
    with open(path, "w") as f:
        json.dump(saved, f)
    assert train.load_run_config(run_copy)[0].landmark_min_separation == 0.0
    old = train.load_run_config(run_copy)[0]
    assert old.replace(landmark_min_separation=CFG.landmark_min_separation) == CFG


def test_mismatched_checkpoint_refused_by_run(run_copy):
    """Resuming with a config of another shape (3 seeds, the checkpoint has 2) is refused."""
    with pytest.raises(ckpt.CheckpointError, match=r"resume: .* has shape \(2,.*\(3,") as err:
        train.run(CFG.replace(seeds=3), run_copy, {}, resume=True, progress_bar=False)
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize("override,needle", [
    (dict(num_codes=16), r"has shape \(2, 8.* in the checkpoint, \(2, 16.* expected"),
    (dict(agent="sac"), "shape|structure differs"),
    (dict(hidden=(16, 16, 16)), "structure differs"),  # one more layer: another tree
], ids=["num_codes", "sac", "hidden"])
def test_mismatched_checkpoint_refused(run_a, env, override, needle):
    other = make_train(CFG.replace(**override), env, len(LABELS))
    abstract = jax.eval_shape(other.init, jax.random.key(CFG.seed))
    with pytest.raises(ckpt.CheckpointError, match="resume: .*(" + needle + ")"):
        ckpt.restore(os.path.join(run_a[0], "checkpoints"), abstract)


def _state_files(run_dir, step):
    root = os.path.join(run_dir, "checkpoints", str(step), "state")
    return [os.path.join(d, f) for d, _, fs in os.walk(root) for f in fs]


# orbax's async reader, failing on the damaged files, posts to a closed asyncio loop: harmless.
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
@pytest.mark.parametrize("damage", ["garble_data", "truncate_all", "drop_metadata"])
def test_corrupt_checkpoint_refused(run_copy, restore, damage):
    files = _state_files(run_copy, 2)
    data = [p for p in files if os.sep + "d" + os.sep in p]  # ocdbt data files
    assert data, files
    if damage == "garble_data":
        for p in data:
            garble(p)
    elif damage == "truncate_all":
        for p in files:
            open(p, "w").close()
    else:
        os.remove(os.path.join(run_copy, "checkpoints", "2", "state", "_METADATA"))
    needle = "structure differs" if damage == "drop_metadata" else "2 .* cannot be read"
    with pytest.raises(ckpt.CheckpointError, match="resume: checkpoint " + needle):
        restore(run_copy)
    # The intact earlier checkpoint still restores.
    state, progress = restore(run_copy, 1)
    assert progress["chunk"] == 1


def test_missing_checkpoint_refused(tmp_path, restore):
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint found"):
        restore(str(tmp_path))


def test_main_resume_of_broken_run_returns_2(run_copy, capsys):
    """``--resume`` on a run whose checkpoints are gone: an error line and status 2, no traceback."""
    shutil.rmtree(os.path.join(run_copy, "checkpoints"))
    assert train.main(["--resume", run_copy, "--no-progress"]) == 2
    assert "no checkpoint found" in capsys.readouterr().err


def test_compile_cache_choice(tmp_path, monkeypatch):
    """``--compile-cache``: a cache JAX already has is kept; "off" sets none; a given directory
    that cannot be made is an error naming the flag; the default comes from $CQM_COMPILE_CACHE."""
    orig = jax.config.jax_compilation_cache_dir
    assert orig, "conftest.py sets the tests' cache"
    assert train.use_compile_cache(str(tmp_path / "other")) == orig
    try:
        jax.config.update("jax_compilation_cache_dir", None)
        assert train.use_compile_cache("off") is None
        assert not jax.config.jax_compilation_cache_dir
        blocker = tmp_path / "a_file"
        blocker.write_text("")
        with pytest.raises(OSError, match="--compile-cache"):
            train.use_compile_cache(str(blocker / "sub"))
        monkeypatch.setenv("CQM_COMPILE_CACHE", str(tmp_path / "from_env"))
        assert train.use_compile_cache(None) == str(tmp_path / "from_env")
        assert os.path.isdir(tmp_path / "from_env")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "from_env")
    finally:
        jax.config.update("jax_compilation_cache_dir", orig)


def test_steps_to_success_reads_first_crossings():
    """A row's evaluation measures the agent at the start of its iteration, trained on the
    previous row's env steps (0 for the first row): that is the count reported."""
    rows = [{"env_steps": 100, "success_any": [0.0, 0.95]},
            {"env_steps": 200, "success_any": [0.5, 0.2]},
            {"env_steps": 300, "success_any": [0.9, 1.0]},
            {"env_steps": 400, "success_any": [0.1, 1.0]}]
    out = train.steps_to_success(rows, 2)
    assert out["env_steps_to_success_0.9"] == [200, 0]
    assert out["env_steps_to_mean_success_0.9"] == 200
    # held: a crossing whose next evaluation is at 0.9 too; member 1's lucky first row is not one
    assert out["env_steps_to_held_success_0.9"] == [None, 200]
    assert out["env_steps_to_held_mean_success_0.9"] is None
    none = train.steps_to_success(rows[1:2], 2)
    assert none == {"env_steps_to_success_0.9": [None, None], "env_steps_to_mean_success_0.9": None,
                    "env_steps_to_held_success_0.9": [None, None],
                    "env_steps_to_held_mean_success_0.9": None}
    # runs that evaluated after the iteration's updates count the row's own env steps
    old = train.steps_to_success(rows, 2, eval_at_start=False)
    assert old == {"env_steps_to_success_0.9": [300, 100], "env_steps_to_mean_success_0.9": 300,
                   "env_steps_to_held_success_0.9": [None, 300],
                   "env_steps_to_held_mean_success_0.9": None}
    # both members held from row 3 on: the mean is held from there as well
    more = rows + [{"env_steps": 500, "success_any": [0.9, 0.9]},
                   {"env_steps": 600, "success_any": [1.0, 1.0]}]
    out = train.steps_to_success(more, 2)
    assert out["env_steps_to_held_success_0.9"] == [400, 200]
    assert out["env_steps_to_mean_success_0.9"] == 200
    assert out["env_steps_to_held_mean_success_0.9"] == 400
    # rows without an evaluation (None) are skipped, not read as a break in the run
    gap = more[:4] + [{"env_steps": 450, "success_any": None}] + more[4:]
    assert train.steps_to_success(gap, 2)["env_steps_to_held_success_0.9"] == [450, 200]
    # rows with wall_s (since session 5): the wall time of the crossing row
    timed = [dict(r, wall_s=10.0 * (k + 1)) for k, r in enumerate(rows)]
    out = train.steps_to_success(timed, 2)
    assert out["env_steps_to_success_0.9"] == [200, 0]
    assert out["wall_s_to_success_0.9"] == [30.0, 10.0]
    assert out["wall_s_to_mean_success_0.9"] == 30.0
