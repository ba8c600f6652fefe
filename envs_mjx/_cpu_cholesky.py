"""A deadlock of batched Cholesky on XLA:CPU with jaxlib 0.10.x, and the way around it.

MJX's constraint solver factors its Hessian with ``jax.scipy.linalg.cho_factor``. On the CPU,
jaxlib 0.10.x lowers a batched Cholesky to its LAPACK FFI kernel (``lapack_spotrf_ffi``), which
for large enough batches (batch x n^3 / 3 >= 200,000: 219 ants of nv 14) splits the batch into
chunks, queues them on XLA's intra-op thread pool and blocks that thread until they finish. With
two such calls running at once on a pool of two threads (a 2-core machine), each waits for
chunks that no free thread is left to run: the program hangs with every thread idle.
``python benchmarks/vq_warmup.py --preset AntUMaze --seeds 4 --iters 1`` (4 members x 64 envs
in one batch) hung so on this repo's 2-core CPU (sessions 7-9); 1 and 2 members did not.

``apply()`` lowers a batched Cholesky on the CPU whose batch x n^3 / 3 reaches ``WORK_LIMIT``
to XLA's own (``stablehlo.cholesky``, which XLA expands into plain loops) instead of the LAPACK
call, on jax < 0.11 only; smaller ones (which LAPACK runs in one thread, no pool) keep LAPACK, and
GPUs and newer jax keep their own lowering. XLA's is slower: one AntUMaze member's 64 ants step
at 826 env steps/s with it, 1,435 with LAPACK (this repo's CPU), so only the batches that can
hang get it. ``WORK_LIMIT`` is half the kernel's threshold, for margin: 2 ant members (128 ants,
117k) get XLA's too. It reaches into private JAX modules, so it checks they are there and does
nothing otherwise. ``envs_mjx`` applies it at import, before anything is traced.
"""

from __future__ import annotations

import math

import jax

APPLIED = False
WORK_LIMIT = 100_000  # batch x n^3 / 3; jaxlib's LAPACK kernel goes parallel at 200,000


def needed() -> bool:
    """jax < 0.11, whose CPU Cholesky goes through the blocking LAPACK batch path."""
    return tuple(int(p) for p in jax.__version__.split(".")[:2]) < (0, 11)


def apply() -> bool:
    """Register XLA's own Cholesky lowering for the CPU where needed; True if it did."""
    global APPLIED
    if APPLIED or not needed():
        return APPLIED
    try:
        from jax._src.interpreters import mlir
        from jax._src.lax import linalg as lax_linalg
        generic = lax_linalg._cholesky_lowering
        lapack = lax_linalg._cholesky_cpu_lowering
        prim = lax_linalg.cholesky_p
    except (ImportError, AttributeError):  # another layout of jax's internals: leave it be
        return False

    def lowering(ctx, operand, **params):
        shape = ctx.avals_in[0].shape
        work = math.prod(shape[:-2]) * shape[-1] ** 3 / 3
        return (generic if work >= WORK_LIMIT else lapack)(ctx, operand, **params)

    mlir.register_lowering(prim, lowering, platform="cpu")
    APPLIED = True
    return True
