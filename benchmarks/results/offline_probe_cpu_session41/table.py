"""Print this folder's table from its probe JSONs (benchmarks/offline_probe.py --out)."""

import glob
import json
import os

here = os.path.dirname(os.path.abspath(__file__))
print("| run | updates | success | success_any | final x-y dist | success by start-goal "
      "distance 0-1 / 1-2 / 2-3 / 3-4 / 4-6 / 6+ | goals >= 3 away | median TD at gap 1 / 16 / 128 | "
      "rho(TD, gap) | update s |")
print("|---|---|---|---|---|---|---|---|---|---|")
for path in sorted(glob.glob(os.path.join(here, "*.json"))):
    with open(path) as f:
        d = json.load(f)
    name = os.path.basename(path)[:-5]
    for r in d["rows"]:
        if r["updates"] not in (5000, 20000):
            continue
        bins = " / ".join("-" if b["success"] is None else f"{b['success']:.2f}"
                          for b in r["bins"])
        far = [b for b in r["bins"] if b["lo"] >= 3 and b["n"]]
        far_s = sum(b["success"] * b["n"] for b in far) / sum(b["n"] for b in far)
        td = r["median_td_by_gap"]
        print(f"| {name} | {r['updates']:,} | {r['success']:.2f} | {r['success_any']:.2f} | "
              f"{r['final_distance']:.2f} | {bins} | {far_s:.2f} | {td['1']:.1f} / {td['16']:.1f} / "
              f"{td['128']:.1f} | {r['spearman_td_gap']:.2f} | {r['train_s']:.0f} |")
