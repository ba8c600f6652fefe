"""Tables of this folder's offline-probe runs (benchmarks/offline_probe.py JSON files):
python benchmarks/results/offline_probe_spiral_cpu_session46/table.py [folder]"""

import glob
import json
import os
import sys


def f(x, fmt="{:.2f}"):
    return "-" if x is None else fmt.format(x)


def main(folder):
    runs = sorted(glob.glob(os.path.join(folder, "*.json")))
    print("| run | updates | phase | success | cross-episode pairs: (d+1)/(geo-r), share below 1, "
          "rho(geo) | cross median TD at geodesic 0-1.4 / 1.4-3 / 3-5 / 5-8 / 8+ | graph, hop "
          "cost 0: max geodesic from the start, rho(maze), top-20's maze geodesic | hop cost 1: "
          "the same | direct from the start: the same | the maze's own top-20 | policy "
          "episodes' pairs 128 apart within the goal radius |")
    print("|---|---:|---|---:|---|---|---|---|---|---:|---:|")
    for path in runs:
        with open(path) as fh:
            run = json.load(fh)
        name = os.path.basename(path)[:-5]
        for r in run["rows"]:
            if r["updates"] % 5000 and r.get("phase", "random") == "random" and r["updates"]:
                continue  # every 5k updates in the first phase; every evaluation after
            cr = r["maze_check"]["cross"]
            tds = " / ".join(f(b["td"], "{:.1f}") for b in cr["median_td_by_geodesic"])
            gc = r.get("graph_check")
            hop = lambda k: (f"{f(gc[k]['max_geodesic'], '{:.1f}')}, {f(gc[k]['rank_corr'])}, "
                             f"{f(gc[k]['top_k_maze_geodesic'], '{:.1f}')}") if gc else "-"
            direct = (f"{f(gc['direct']['max'], '{:.1f}')}, {f(gc['direct']['rank_corr'])}, "
                      f"{f(gc['direct']['top_k_maze_geodesic'], '{:.1f}')}") if gc else "-"
            ideal = f(gc["ideal_top_k_maze_geodesic"], "{:.1f}") if gc else "-"
            print(f"| {name} | {r['updates']} | {r.get('phase', 'random')} | {f(r['success'])} | "
                  f"{f(cr['ratio'])}, {f(cr['below'])}, {f(cr['rank_corr'])} | {tds} | "
                  f"{hop('hop0')} | {hop('hop1')} | {direct} | {ideal} | "
                  f"{f(r.get('policy_stay'))} |")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__)))
