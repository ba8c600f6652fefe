"""Shared test setup.

- A persistent XLA compilation cache so that identical programs (the same tiny trainer built
  twice, the notebook's run) compile once per test session.
- XLA's CPU compiler set for compile speed (``XLA_FLAGS``, set before JAX starts, so the
  subprocesses of the sharding, notebook and LAPACK tests get them too): optimisation level 0,
  the ``FAST_COMPILE`` preset, LLVM's expensive passes off. Most tests spend their time
  compiling tiny programs. The tiny trainer's chunk (2 seeds) on this 2-core CPU: 90 s to
  compile at the defaults, 56-77 s at level 0, 43-48 s with the preset too (session 13, two
  compiles at a time; it then runs 2-3 s instead of 0.3 s). Tests that spend their time
  running (the learning checks) compile at XLA's defaults through ``compile_opts.FULL_OPT``.
  The flags choose how the CPU backend generates code; the programs' HLO and what they
  compute are the tests' to check either way.
- ``pytest_collection_modifyitems``: test files in the order of ``FILE_ORDER`` (longest
  first, measured), which the 2 xdist workers take in turn (``--no-loadscope-reorder``; xdist
  would otherwise order files by their number of tests, which put the longest, one-test
  sharding file last).
"""

import os
import tempfile

_FLAGS = ("--xla_backend_optimization_level=0",
          "--xla_cpu_opt_preset=CPU_OPT_PRESET_FAST_COMPILE",
          "--xla_llvm_disable_expensive_passes=true")
for _flag in _FLAGS:
    if _flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + _flag).strip()

import jax  # noqa: E402 (after XLA_FLAGS)

_CACHE = os.environ.setdefault("JAX_COMPILATION_CACHE_DIR",
                               os.path.join(tempfile.gettempdir(), "cqm_jax_test_xla_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


# Longest first (seconds of one file's tests in session 51's --durations run at session 50's
# code, this 2-core machine, both workers busy: test_vision_trainer 372, test_train 295,
# test_vqvae 155, test_point 141, test_sharding 140, test_offline_probe 135, test_agents 130,
# test_member_map 96, test_ant 96, test_vision 80, test_notebook 76, the rest under 40;
# test_baseline's 208 less its learning check's 117, now in the slow run, and
# test_vision_trainer's chunk left XLA's defaults after that run, so those two are estimates). test_train (which compiles the
# tiny trainer) runs well before test_sharding, test_member_map and test_notebook, which then
# find its program in the persistent cache. Files not listed run after these.
FILE_ORDER = ("test_vision_trainer.py", "test_train.py", "test_vqvae.py", "test_point.py",
              "test_sharding.py", "test_offline_probe.py", "test_agents.py", "test_member_map.py",
              "test_ant.py", "test_baseline.py", "test_vision.py", "test_notebook.py",
              "test_cpu_linalg.py", "test_eval_goals.py", "test_buffer.py", "test_plot_results.py",
              "test_curriculum.py", "test_graph.py", "test_inspect_run.py", "test_waypoints.py",
              "test_profile_trace.py", "test_vq_position_probe.py", "test_bin_metrics.py")


def pytest_collection_modifyitems(session, config, items):
    rank = {name: i for i, name in enumerate(FILE_ORDER)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable within a file
