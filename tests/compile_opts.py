"""``FULL_OPT``: ``jax.jit(..., compiler_options=FULL_OPT)`` compiles with XLA's default CPU
settings (optimisation level 3, the default preset, LLVM's expensive passes on) for tests that
spend their time running, not compiling; ``conftest.py`` sets fast-compile flags for everything
else."""

FULL_OPT = {"xla_backend_optimization_level": 3, "xla_cpu_opt_preset": "CPU_OPT_PRESET_DEFAULT",
            "xla_llvm_disable_expensive_passes": False}
