"""envs_mjx's mend for jaxlib 0.10's batched-Cholesky deadlock on the CPU (envs_mjx/_cpu_cholesky)."""

import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs_mjx  # noqa: F401  (applies the mend at import)
from envs_mjx import _cpu_cholesky

pytestmark = pytest.mark.skipif(
    jax.default_backend() != "cpu" or not _cpu_cholesky.needed(),
    reason="the mend is for jax < 0.11 on the CPU")


def _spd(batch, n, seed=0):
    a = np.random.default_rng(seed).normal(size=(batch, n, n)).astype(np.float32)
    return a @ np.swapaxes(a, -1, -2) + n * np.eye(n, dtype=np.float32)


def test_large_batches_lower_to_xla_cholesky_small_ones_keep_lapack():
    assert _cpu_cholesky.APPLIED
    chol = jax.jit(jnp.linalg.cholesky)
    big = chol.lower(jax.ShapeDtypeStruct((256, 14, 14), jnp.float32)).as_text()  # 4 ant members
    small = chol.lower(jax.ShapeDtypeStruct((64, 14, 14), jnp.float32)).as_text()  # 1 member
    assert "potrf" not in big and "cholesky" in big
    assert "potrf" in small


@pytest.mark.parametrize("batch", [64, 1200])
def test_both_lowerings_agree_with_numpy(batch):
    m = _spd(batch, 14)
    got = np.asarray(jax.jit(jnp.linalg.cholesky)(m))
    want = np.linalg.cholesky(m.astype(np.float64))
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_concurrent_large_batched_choleskys_finish():
    """Two independent batched Choleskys started from multi-threaded kernels: without the mend
    this hung on a 2-core CPU in every try (batch 1,200 and more, n 14)."""
    code = textwrap.dedent("""
        import jax, jax.numpy as jnp
        import envs_mjx
        eye = jnp.eye(14)
        @jax.jit
        def f(a):
            out = 0.0
            for i in range(2):
                x = jnp.tanh(a * (i + 1.0)) + jnp.sin(a + i)
                out = out + jnp.linalg.cholesky(x @ jnp.swapaxes(x, -1, -2) + 14 * eye).sum()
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
        pytest.fail("batched Choleskys hung (the jaxlib 0.10 LAPACK batch deadlock)")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "done True" in out.stdout
