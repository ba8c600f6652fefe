"""What every benchmark records with its rows (card, versions, date and the command), and how
the benchmarks read a saved training run back."""

from __future__ import annotations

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


def load_run(run_dir: str) -> tuple[dict, list[dict]]:
    """``(config.json, metrics.jsonl rows)`` of a run directory ``python -m cqm_jax.train``
    wrote; ``ValueError`` naming the directory when either file is missing."""
    paths = [os.path.join(run_dir, name) for name in ("config.json", "metrics.jsonl")]
    missing = [os.path.basename(p) for p in paths if not os.path.isfile(p)]
    if missing:
        raise ValueError(f"run_dir: {run_dir!r} has no {' or '.join(missing)}")
    with open(paths[0]) as f:
        cfg = json.load(f)
    with open(paths[1]) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    return cfg, rows
