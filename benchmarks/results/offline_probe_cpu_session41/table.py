"""Print this folder's tables from its probe JSONs (benchmarks/offline_probe.py --out).

One evaluation swings (a deterministic TD3 policy changes between updates), so beside the
20k-update evaluation each row gives the mean of the 15k and 20k ones.

    python table.py [FOLDER ...]     # default: this folder (session 42's: ../offline_probe_cpu_session42)
"""

import glob
import json
import os
import sys

folders = sys.argv[1:] or [os.path.dirname(os.path.abspath(__file__))]


def far(row, lo=3.0):
    """Success over the goals at least ``lo`` from the start (count-weighted over the bins)."""
    bins = [b for b in row["bins"] if b["lo"] >= lo and b["n"]]
    return sum(b["success"] * b["n"] for b in bins) / sum(b["n"] for b in bins)


runs = {}
for path in sorted(p for d in folders for p in glob.glob(os.path.join(d, "*.json"))):
    with open(path) as f:
        runs[os.path.basename(path)[:-5]] = {r["updates"]: r for r in json.load(f)["rows"]}

print("| run | success at 20k | goals >= 3 away at 20k | success, mean of 15k and 20k | "
      "goals >= 3 away, mean of 15k and 20k | by start-goal distance at 20k: 0-1 / 1-2 / 2-3 / "
      "3-4 / 4-6 / 6+ | median TD at gap 1 / 16 / 128 (20k) | rho(TD, gap) | 20k updates, s |")
print("|---|---|---|---|---|---|---|---|---|")
for name, rows in runs.items():
    a, b = rows[15000], rows[20000]
    bins = " / ".join("-" if x["success"] is None else f"{x['success']:.2f}" for x in b["bins"])
    td = b["median_td_by_gap"]
    print(f"| {name} | {b['success']:.2f} | {far(b):.2f} | {(a['success'] + b['success']) / 2:.2f} "
          f"| {(far(a) + far(b)) / 2:.2f} | {bins} | {td['1']:.1f} / {td['16']:.1f} / "
          f"{td['128']:.1f} | {b['spearman_td_gap']:.2f} | {b['train_s']:.0f} |")
