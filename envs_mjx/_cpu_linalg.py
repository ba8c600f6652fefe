"""A deadlock of batched LAPACK calls on XLA:CPU with jaxlib 0.10.x, and the way around it.

MJX's Newton solver factors its Hessian with ``jax.scipy.linalg.cho_factor`` and solves with
``cho_solve`` (triangular solves). On the CPU, jaxlib 0.10.x lowers both to LAPACK FFI kernels
(``lapack_spotrf_ffi``, ``lapack_strsm_ffi``) which, for large enough batches, split the batch
into chunks, queue them on XLA's intra-op thread pool and block their own pool thread until the
chunks finish (gdb on the hung trainer: both pool threads in ``jax::ParallelBatchMap`` ->
``absl::BlockingCounter::Wait``). The Cholesky kernel goes parallel at batch x n^3 / 3 >= 200,000
(read from its disassembly: 219 ants of nv 14), the triangular solve at about batch x n^2 x k
>= 200,000 (k right-hand sides: two solves of n 14, k 1 in one program hung at a batch of 1,024
and ran at 1,020). With two such calls running at once on a pool of two threads (a 2-core
machine), each waits for chunks that no free thread is left to run: the program hangs with
every thread idle. ``python benchmarks/vq_warmup.py --preset AntUMaze --seeds 4 --iters 1``
(4 members x 64 envs in one batch) hung so on this repo's 2-core CPU (sessions 7-9); 1 and 2
members did not. Two independent Choleskys of n 14 in one program
(``tests/test_cpu_linalg.py``'s) hung at batches of 600 and more in every try and ran at
210-300 (3,000 calls each).

``apply()`` lowers such batched Choleskys and triangular solves whose work reaches
``WORK_LIMIT`` (half the kernels' thresholds, for margin) to XLA's own (``stablehlo.cholesky``,
``stablehlo.triangular_solve``, which XLA expands into plain loops) instead of LAPACK, on the
CPU and jax < 0.11 only; smaller ones (which LAPACK runs in one thread, no pool) keep LAPACK,
and GPUs and newer jax keep their own lowering. XLA's Cholesky is slower: one AntUMaze member's
64 ants step at 879 env steps/s with it for every batch, 1,345 with LAPACK (this repo's CPU,
``benchmarks/cpu_linalg_cost.py``), so only the batches that can hang get it; 2 ant members
(128 ants, Cholesky work 117k) get it too.
Shapes with symbolic dimensions (``jax.export``) take XLA's. It reaches into private JAX
modules, so it checks they are there and does nothing otherwise. ``envs_mjx`` applies it at
import: anything compiled before that import keeps LAPACK.
"""

from __future__ import annotations

import math

import jax

APPLIED = False
WORK_LIMIT = 100_000  # the LAPACK kernels go parallel at about 200,000 (see above)


def needed() -> bool:
    """jax < 0.11, whose CPU LAPACK calls go through the blocking batch path."""
    return tuple(int(p) for p in jax.__version__.split(".")[:2]) < (0, 11)


def cholesky_work(a_shape) -> float:
    """batch x n^3 / 3 of a batched Cholesky of ``a_shape`` (..., n, n)."""
    return math.prod(a_shape[:-2]) * a_shape[-1] ** 3 / 3


def trsm_work(a_shape, b_shape, left_side: bool) -> float:
    """batch x n^2 x k of a batched triangular solve (a: (..., n, n), b: (..., n, k) on the
    left, (..., k, n) on the right)."""
    k = b_shape[-1] if left_side else b_shape[-2]
    return math.prod(b_shape[:-2]) * a_shape[-1] ** 2 * k


def register(mode: str = "by_size") -> bool:
    """Register CPU lowerings of Cholesky and triangular solve: ``"by_size"`` (the mend: XLA's
    from ``WORK_LIMIT`` on, LAPACK below), ``"xla"`` (XLA's for every batch) or ``"lapack"``
    (jaxlib's own, the mend undone; ``benchmarks/cpu_linalg_cost.py`` times all three). False,
    registering nothing, where jax's internals are laid out otherwise."""
    if mode not in ("by_size", "xla", "lapack"):
        raise ValueError(f"mode: must be 'by_size', 'xla' or 'lapack', got {mode!r}")
    try:
        from jax._src import core
        from jax._src.interpreters import mlir
        from jax._src.lax import linalg as lax_linalg
        chol = (lax_linalg.cholesky_p, lax_linalg._cholesky_lowering,
                lax_linalg._cholesky_cpu_lowering)
        trsm = (lax_linalg.triangular_solve_p, lax_linalg._triangular_solve_lowering,
                lax_linalg._triangular_solve_cpu_lower)
        is_constant = core.is_constant_shape
    except (ImportError, AttributeError):  # another layout of jax's internals: leave it be
        return False

    def by_size(generic, lapack, work):
        def lowering(ctx, *args, **params):
            shapes = [aval.shape for aval in ctx.avals_in]
            small = all(is_constant(s) for s in shapes) and work(shapes, params) < WORK_LIMIT
            return (lapack if small else generic)(ctx, *args, **params)
        return lowering

    works = (lambda s, p: cholesky_work(s[0]), lambda s, p: trsm_work(s[0], s[1], p["left_side"]))
    for (prim, generic, lapack), work in zip((chol, trsm), works):
        rule = {"by_size": by_size(generic, lapack, work), "xla": generic, "lapack": lapack}[mode]
        mlir.register_lowering(prim, rule, platform="cpu")
    return True


def apply() -> bool:
    """Register the size-dispatching lowerings for the CPU where needed; True if it did."""
    global APPLIED
    if not APPLIED and needed():
        APPLIED = register("by_size")
    return APPLIED
