"""``notebooks/quickstart.ipynb`` runs top to bottom (nbclient, a fresh kernel) on the tiny config.

The kernel inherits the environment: ``CQM_NOTEBOOK_PRESET=tiny`` picks the config, the
persistent compilation cache of ``conftest.py`` (``JAX_COMPILATION_CACHE_DIR``) lets it reuse
the tiny trainer that ``test_train.py`` compiles (same config, same jitted functions), and
``PYTHONPATH`` makes the repository importable from the scratch working directory.
"""

import os
import sys

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import results_io  # noqa: E402
NOTEBOOK = os.path.join(ROOT, "notebooks", "quickstart.ipynb")


def test_committed_notebook_has_no_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.outputs and cell.execution_count is None, cell.source[:60]
    install = nb.cells[1].source
    assert "pip install" in install
    assert all(line.lstrip().startswith("#") for line in install.splitlines() if line.strip())


def test_quickstart_runs_on_tiny(tmp_path, monkeypatch):
    monkeypatch.setenv("CQM_NOTEBOOK_PRESET", "tiny")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", os.environ["JAX_COMPILATION_CACHE_DIR"])
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (ROOT, os.environ.get("PYTHONPATH")) if p))
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, with the cell and traceback, on any error
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "chunk 2/2" in text and "critic_lr=0.0003/seed0" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3, "expected the curves and one graph per seed drawn inline"


RESULTS_NOTEBOOK = os.path.join(ROOT, "notebooks", "results.ipynb")


def test_results_notebook_redraws_saved_runs(tmp_path, monkeypatch):
    """The results notebook reads benchmarks/results/ and prints every saved run's members."""
    import json

    results = os.path.join(ROOT, "benchmarks", "results")
    monkeypatch.setenv("CQM_RESULTS_DIR", results)
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(RESULTS_NOTEBOOK, as_version=4)
    assert all(not c.outputs for c in nb.cells if c.cell_type == "code")
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    images = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if "image/png" in o.get("data", {})]
    runs = sorted(d for d in os.listdir(results)
                  if results_io.metrics_path(os.path.join(results, d)) is not None)
    assert runs and images
    for run in runs:
        with open(os.path.join(results, run, "config.json")) as f:
            for member in json.load(f)["members"]:
                assert f"{run:32} {member:28}" in text, (run, member)
        summary_path = os.path.join(results, run, "summary.json")
        if not os.path.exists(summary_path):
            continue
        with open(summary_path) as f:
            summary = json.load(f)
        # the notebook counts env steps to 0.9 as train.steps_to_success did for summary.json
        with open(os.path.join(results, run, "config.json")) as f:
            members = json.load(f)["members"]
        for member, steps in zip(members, summary.get("env_steps_to_success_0.9") or []):
            row = next(line for line in text.splitlines()
                       if line.startswith(f"{run:32} {member:28}"))
            assert row.split()[3] == str(steps), (run, member, row, steps)
        if summary.get("wall_s_to_mean_success_0.9") is not None:
            assert str(summary["wall_s_to_mean_success_0.9"]) in text, run
    # images against states (issue #8): each -Viz run beside its state env's reference run,
    # the state run's success read at its last evaluation at or before the -Viz run's last
    refs = {"PointNMaze-Viz": "pointn_h100_session33", "PointSpiralMaze-Viz": "pointspiral_h200_session34"}
    for run in runs:
        cfg, viz_rows = results_io.load_run(os.path.join(results, run))
        env = cfg["config"]["env"]
        if env not in refs or not os.path.isdir(os.path.join(results, refs[env])):
            continue
        state_rows = results_io.load_run(os.path.join(results, refs[env]))[1]
        steps = viz_rows[-1]["env_steps"]
        state_at = [r for r in state_rows if r["env_steps"] <= steps]
        state_mean = (sum(state_at[-1]["success_any"]) / len(state_at[-1]["success_any"])
                      if state_at else None)
        want = "-" if state_mean is None else f"{state_mean:.2f}"
        row = next(line for line in text.splitlines() if line.startswith(f"{run:36} {refs[env]:28}"))
        viz_mean = sum(viz_rows[-1]["success_any"]) / len(viz_rows[-1]["success_any"])
        assert row.split()[2:] == [str(steps), f"{viz_mean:.2f}", want], row
