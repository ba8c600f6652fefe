"""What every benchmark records with its rows: card, versions, date and the command."""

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
