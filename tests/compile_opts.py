"""``FULL_OPT``: ``jax.jit(..., compiler_options=FULL_OPT)`` compiles at XLA's default CPU
optimisation level (3) for tests that spend their time running, not compiling; ``conftest.py``
sets level 0 for everything else."""

FULL_OPT = {"xla_backend_optimization_level": 3}
