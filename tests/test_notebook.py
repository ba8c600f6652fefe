"""``notebooks/quickstart.ipynb`` runs top to bottom (nbclient, a fresh kernel) on the tiny config.

The kernel inherits the environment: ``CQM_NOTEBOOK_PRESET=tiny`` picks the config, the
persistent compilation cache of ``conftest.py`` (``JAX_COMPILATION_CACHE_DIR``) lets it reuse
the tiny trainer that ``test_train.py`` compiles (same config, same jitted functions), and
``PYTHONPATH`` makes the repository importable from the scratch working directory.
"""

import os

import nbformat
from nbclient import NotebookClient

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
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
