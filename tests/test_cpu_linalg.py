"""envs_mjx's mend for jaxlib 0.10's batched-LAPACK deadlock on the CPU (envs_mjx/_cpu_linalg)."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import lax

import envs_mjx  # noqa: F401  (applies the mend at import)
from envs_mjx import _cpu_linalg

pytestmark = pytest.mark.skipif(
    jax.default_backend() != "cpu" or not _cpu_linalg.needed(),
    reason="the mend is for jax < 0.11 on the CPU")


def _spd(batch, n, seed=0):
    a = np.random.default_rng(seed).normal(size=(batch, n, n)).astype(np.float32)
    return a @ np.swapaxes(a, -1, -2) + n * np.eye(n, dtype=np.float32)


def _lower_solve(a, b):
    return lax.linalg.triangular_solve(a, b, left_side=True, lower=True)


def test_large_batches_lower_to_xla_small_ones_keep_lapack():
    assert _cpu_linalg.APPLIED
    chol = jax.jit(jnp.linalg.cholesky)
    mat = lambda b: jax.ShapeDtypeStruct((b, 14, 14), jnp.float32)
    big = chol.lower(mat(256)).as_text()  # 4 ant members x 64 envs: work 234k
    small = chol.lower(mat(64)).as_text()  # 1 member: 58.5k
    assert "potrf" not in big and "cholesky" in big
    assert "potrf" in small
    solve = jax.jit(_lower_solve)
    rhs = lambda b: jax.ShapeDtypeStruct((b, 14, 1), jnp.float32)
    big = solve.lower(mat(1024), rhs(1024)).as_text()  # work 200.7k
    small = solve.lower(mat(256), rhs(256)).as_text()  # 50k
    assert "trsm" not in big and "triangular_solve" in big
    assert "trsm" in small


def test_symbolic_shapes_take_xla_lowering():
    (b,) = jax.export.symbolic_shape("b")
    exp = jax.export.export(jax.jit(jnp.linalg.cholesky), platforms=["cpu"])(
        jax.ShapeDtypeStruct((b, 14, 14), jnp.float32))
    m = _spd(3, 14)
    np.testing.assert_allclose(np.asarray(exp.call(m)), np.linalg.cholesky(m), rtol=1e-4,
                               atol=1e-4)


@pytest.mark.parametrize("batch", [64, 1200])
def test_both_lowerings_agree_with_numpy(batch):
    m = _spd(batch, 14)
    got = np.asarray(jax.jit(jnp.linalg.cholesky)(m))
    want = np.linalg.cholesky(m.astype(np.float64))
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    rhs = np.random.default_rng(1).normal(size=(batch, 14, 1)).astype(np.float32)
    x = np.asarray(jax.jit(_lower_solve)(want.astype(np.float32), rhs))
    np.testing.assert_allclose(want @ x, rhs, rtol=1e-4, atol=1e-4)


def test_non_positive_definite_gives_nan_on_both_lowerings():
    for batch in (8, 1200):
        m = _spd(batch, 14)
        m[0, 3, 3] = -50.0
        out = np.asarray(jax.jit(jnp.linalg.cholesky)(m))
        assert np.isnan(out[0]).any() and np.isfinite(out[1:]).all()


@pytest.mark.parametrize("op", ["cholesky", "cho_solve"])
def test_concurrent_large_batched_calls_finish(op):
    """Two independent batched Choleskys (cho_solves) started from multi-threaded kernels, on
    two CPUs: without the mend this hung on this repo's 2-core CPU in every try (Cholesky
    batch 1,200, n 14; cho_solve 1,200)."""
    call = ("jnp.linalg.cholesky(m).sum()" if op == "cholesky" else
            "jax.scipy.linalg.cho_solve((jnp.linalg.cholesky(m), True), m[..., :1]).sum()")
    code = textwrap.dedent(f"""
        import os
        if hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > 2:
            os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:2])  # a 2-thread pool
        import jax, jax.numpy as jnp, jax.scipy.linalg
        import envs_mjx
        eye = jnp.eye(14)
        @jax.jit
        def f(a):
            out = 0.0
            for i in range(2):
                x = jnp.tanh(a * (i + 1.0)) + jnp.sin(a + i)
                m = x @ jnp.swapaxes(x, -1, -2) + 14 * eye
                out = out + {call}
            return out
        a = jax.random.normal(jax.random.key(0), (1200, 14, 14))
        for _ in range(100):
            r = f(a).block_until_ready()
        print("done", bool(jnp.isfinite(r)))
    """)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    try:
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=240, env=env)
    except subprocess.TimeoutExpired:
        pytest.fail(f"batched {op} calls hung (the jaxlib 0.10 LAPACK batch deadlock)")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "done True" in out.stdout
