"""benchmarks/inspect_run.py's graph summary: edges, cutoff share, components and sinks."""

import os
import sys

import numpy as np

from cqm_jax.graph import floyd_warshall

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import inspect_run  # noqa: E402


def _floyd(ed):
    return np.asarray(floyd_warshall(np.asarray(ed, np.float32))[0])


def test_graph_structure_finds_components_and_sinks():
    inf = np.inf
    # nodes 0 <-> 1 (a cycle), 1 -> 2, 2 <-> 3 (a cycle no edge leaves), node 4 alone,
    # slot 5 empty (its edges must be ignored)
    ed = np.full((6, 6), inf)
    ed[0, 1], ed[1, 0], ed[1, 2], ed[2, 3], ed[3, 2] = 2.0, 3.0, 9.0, 4.0, 12.0
    ed[5, 0] = ed[0, 5] = 1.0
    mask = np.array([1, 1, 1, 1, 1, 0], bool)
    out = inspect_run.graph_structure(ed, _floyd(np.where(mask[:, None] & mask[None], ed, inf)),
                                      mask, cutoff=5.0)
    assert out["edges"] == 5
    assert out["edges_under_cutoff"] == 3 / 5
    assert out["median_edge_d"] == 4.0
    assert out["components"] == 3  # {0, 1}, {2, 3}, {4}
    assert out["largest_component"] == 2
    assert out["sink_components"] == 2  # {2, 3} and the isolated {4}; {0, 1} leads to 2


def test_graph_structure_of_a_strongly_connected_graph():
    ed = np.array([[np.inf, 1.0, np.inf], [np.inf, np.inf, 1.0], [1.0, np.inf, np.inf]])
    out = inspect_run.graph_structure(ed, _floyd(ed), np.ones(3, bool), cutoff=0.5)
    assert (out["components"], out["largest_component"], out["sink_components"]) == (1, 3, 1)
    assert out["edges_under_cutoff"] == 0.0


def test_recut_values_are_checked_before_anything_loads(tmp_path):
    import subprocess
    for bad in ("7,abc", "7,-3"):
        r = subprocess.run([sys.executable, os.path.join(ROOT, "benchmarks", "inspect_run.py"),
                            str(tmp_path / "no_run"), "--recut", bad],
                           capture_output=True, text=True)
        assert r.returncode == 2 and "--recut" in r.stderr and bad in r.stderr, r.stderr
