"""Shared test setup.

- A persistent XLA compilation cache so that identical programs (the same tiny trainer built
  twice, the notebook's run) compile once per test session.
- XLA's CPU backend at optimisation level 0 (``XLA_FLAGS``, set before JAX starts, so the
  subprocesses of the sharding, notebook and LAPACK tests get it too). Most tests spend their
  time compiling tiny programs; at level 0 the tiny trainer's chunk compiled in 56 s instead of
  90 s on a 2-core CPU (and ran 0.66 s instead of 0.32 s). Tests that spend their time running
  (the learning checks) compile their programs at XLA's default level through
  ``compile_opts.FULL_OPT``. The flag is the CPU backend's code-generation level; the
  programs' HLO and what they compute are the tests' to check either way.
"""

import os
import tempfile

_FLAG = "--xla_backend_optimization_level=0"
if _FLAG.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _FLAG).strip()

import jax  # noqa: E402 (after XLA_FLAGS)

_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                               os.path.join(tempfile.gettempdir(), "cqm_jax_test_xla_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
