"""Rewrite PNG figures as 256-colour palette PNGs (``cqm_jax.plots.palette_png_bytes``), in place.

    python benchmarks/shrink_pngs.py                      # every tracked PNG under benchmarks/results
    python benchmarks/shrink_pngs.py a.png b.png --dry-run

Why: every file of the repository travels with each GPU call (64 MiB together, the wheels
included), and the figures under benchmarks/results were 19 MB of the tree in session 38.
The figures the trainer and the benchmark scripts write are palette PNGs since then
(``plots.save_png``); this brings the older ones to the same form. A file already in palette
mode, or one the palette would not make smaller, is left as it is. The figures are drawings
of the runs' ``metrics.jsonl`` / ``diag.json`` (``plot_results.py`` and the notebook redraw
them); the data files are not touched.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
from cqm_jax.plots import palette_png_bytes  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))


def tracked_pngs(under: str = "benchmarks/results") -> list[str]:
    out = subprocess.run(["git", "-C", ROOT, "ls-files", "-z", "--", f"{under}/*.png"],
                         capture_output=True, text=True, check=True).stdout
    return [os.path.join(ROOT, p) for p in out.split("\0") if p]


def shrink(path: str, dry_run: bool = False) -> tuple[int, int]:
    """(bytes before, bytes after) of ``path``; rewritten unless ``dry_run``, already palette,
    or no smaller."""
    from PIL import Image

    before = os.path.getsize(path)
    with Image.open(path) as im:
        if im.mode == "P":
            return before, before
        data = palette_png_bytes(im)
    if len(data) >= before:
        return before, before
    if not dry_run:
        tmp = path + ".tmp"
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    return before, len(data)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("paths", nargs="*", help="PNG files (default: the tracked ones under "
                    "benchmarks/results)")
    ap.add_argument("--dry-run", action="store_true", help="report the sizes, write nothing")
    args = ap.parse_args()
    paths = args.paths or tracked_pngs()
    total_before = total_after = changed = 0
    for p in paths:
        if not p.lower().endswith(".png"):
            raise ValueError(f"paths: not a .png file: {p!r}")
        b, a = shrink(p, args.dry_run)
        total_before, total_after, changed = total_before + b, total_after + a, changed + (a < b)
    verb = "would shrink" if args.dry_run else "shrank"
    print(f"{verb} {changed} of {len(paths)} PNGs: {total_before:,} -> {total_after:,} bytes")


if __name__ == "__main__":
    main()
