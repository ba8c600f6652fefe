"""What every benchmark records with its rows (card, versions, date and the command), and how
the benchmarks read a saved training run back."""

from __future__ import annotations

import gzip
import json
import os
import platform
import sys
import time


def save_results(path: str | None, rows: list[dict], **extra) -> None:
    """Write ``{"meta": ..., "rows": rows}`` to ``path`` (nothing if None)."""
    import jax
    meta = dict(device=str(jax.devices()[0].device_kind), jax=jax.__version__,
                python=platform.python_version(), date=time.strftime("%Y-%m-%d"),
                command=" ".join(sys.argv), cpu_count=os.cpu_count(),
                xla_flags=os.environ.get("XLA_FLAGS", ""), **extra)
    if path:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        with open(path, "w") as f:
            json.dump(dict(meta=meta, rows=rows), f, indent=1)


METRICS_NAMES = ("metrics.jsonl", "metrics.jsonl.gz")


def metrics_path(run_dir: str) -> str | None:
    """The run's ``metrics.jsonl``, or the ``metrics.jsonl.gz`` that committed results keep
    (large CPU runs are stored gzipped so that a device call's copy of the tree stays under its
    64 MiB); None when neither is there."""
    for name in METRICS_NAMES:
        path = os.path.join(run_dir, name)
        if os.path.isfile(path):
            return path
    return None


def read_metrics(path: str) -> list[dict]:
    """The rows of a ``metrics.jsonl`` (plain or gzipped, by its name)."""
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        return [json.loads(line) for line in f if line.strip()]


def load_run(run_dir: str) -> tuple[dict, list[dict]]:
    """``(config.json, metrics.jsonl rows)`` of a run directory ``python -m cqm_jax.train``
    wrote (``metrics.jsonl.gz`` read as well); ``ValueError`` naming the directory when either
    file is missing."""
    cfg_path = os.path.join(run_dir, "config.json")
    rows_path = metrics_path(run_dir)
    missing = ([] if os.path.isfile(cfg_path) else ["config.json"]) + (
        [] if rows_path else ["metrics.jsonl"])
    if missing:
        raise ValueError(f"run_dir: {run_dir!r} has no {' or '.join(missing)}")
    with open(cfg_path) as f:
        cfg = json.load(f)
    return cfg, read_metrics(rows_path)
