#!/usr/bin/env python3
"""Our filter against the classical references, cell by cell.

Reads the cells that `hybridpf-train validate --dump DIR` wrote (NAME.json
holds our CD and P2M, the noisy input's, the mesh, size, noise and level) and
the sweep's results.json for the same DIR (or, with --ours, the CD and P2M of
another `validate --json` run on the same clouds), and prints Markdown:

* per (points, noise, level): the classical configuration with the best mean
  CD over the shapes (and, separately, the best mean P2M), as a user tuning
  one setting per noise level by hand would pick it after the fact; our mean
  CD / P2M and the ratio to it; the worst shape's ratio (ours over that
  configuration on the same shape);
* per shape and cell: ours, the noisy input, the best classical (that
  shape's own best configuration) and the ratios.

Standard library only.
"""
import argparse
import collections
import json
import os
import statistics
import sys


def load(cells_dir, results, ours, meshes):
    sweep = json.load(open(results))["cells"]
    override = {}
    if ours:
        for line in open(ours):
            if line.strip():
                r = json.loads(line)
                override[(r["mesh"], r["points"], r["noise"], r["level"])] = r
    rows = []
    for entry in sorted(os.listdir(cells_dir)):
        if not entry.endswith(".json"):
            continue
        info = json.load(open(os.path.join(cells_dir, entry)))
        name = info.get("cell")
        if name is None or name not in sweep:
            continue
        if meshes and info["mesh_name"] not in meshes:
            continue
        if ours:
            r = override.get((info["mesh_name"], info["points"], info["noise"], info["level"]))
            if r is None:
                continue
            info.update(cd=r["cd"], p2m=r["p2m"])
        rows.append((info, sweep[name]["configs"]))
    if not rows:
        sys.exit("no cell of %s is in %s" % (cells_dir, results))
    return rows


def ratio(a, b):
    return a / b if b > 0 else float("inf")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cells", required=True)
    ap.add_argument("--results", required=True)
    ap.add_argument("--ours", help="validate --json lines whose CD and P2M replace the cells' own (another model or rule on the same clouds)")
    ap.add_argument("--meshes", help="only these meshes (comma-separated names)")
    ap.add_argument("--per-shape", action="store_true")
    args = ap.parse_args()
    meshes = set(args.meshes.split(",")) if args.meshes else None
    rows = load(args.cells, args.results, args.ours, meshes)
    groups = collections.OrderedDict()
    for info, configs in sorted(rows, key=lambda r: (r[0]["points"], r[0]["noise"], r[0]["level"], r[0]["mesh_name"])):
        groups.setdefault((info["points"], info["noise"], info["level"]), []).append((info, configs))

    print("| points | noise | level | shapes | noisy CD | ours CD | best classical CD (config) | ratio | worst shape ratio | ours P2M | best classical P2M (config) | ratio | worst shape ratio |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for (points, noise, level), cells in groups.items():
        names = set.intersection(*[set(c) for _, c in cells])
        def best(metric):
            means = {n: statistics.mean(c[n][metric] for _, c in cells) for n in names}
            name = min(means, key=means.get)
            return name, means[name]
        cd_cfg, cd_best = best("cd")
        p2m_cfg, p2m_best = best("p2m")
        ours_cd = statistics.mean(i["cd"] for i, _ in cells)
        ours_p2m = statistics.mean(i["p2m"] for i, _ in cells)
        worst_cd = max(cells, key=lambda r: ratio(r[0]["cd"], r[1][cd_cfg]["cd"]))
        worst_p2m = max(cells, key=lambda r: ratio(r[0]["p2m"], r[1][p2m_cfg]["p2m"]))
        print("| %d | %s | %.1f %% | %d | %.2f | %.2f | %.2f (%s) | **%.2f** | %.2f (%s) | %.2f | %.2f (%s) | **%.2f** | %.2f (%s) |" % (
            points, noise, level * 100, len(cells),
            statistics.mean(i["noisy_cd"] for i, _ in cells), ours_cd, cd_best, cd_cfg, ratio(ours_cd, cd_best),
            ratio(worst_cd[0]["cd"], worst_cd[1][cd_cfg]["cd"]), worst_cd[0]["mesh_name"],
            ours_p2m, p2m_best, p2m_cfg, ratio(ours_p2m, p2m_best),
            ratio(worst_p2m[0]["p2m"], worst_p2m[1][p2m_cfg]["p2m"]), worst_p2m[0]["mesh_name"]))

    if args.per_shape:
        print()
        print("| mesh | points | noise | level | noisy CD | ours CD | best classical CD (config) | ratio | noisy P2M | ours P2M | best classical P2M (config) | ratio |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for (points, noise, level), cells in groups.items():
            for info, configs in cells:
                cd_cfg = min(configs, key=lambda n: configs[n]["cd"])
                p2m_cfg = min(configs, key=lambda n: configs[n]["p2m"])
                print("| %s | %d | %s | %.1f %% | %.2f | %.2f | %.2f (%s) | %.2f | %.2f | %.2f | %.2f (%s) | %.2f |" % (
                    info["mesh_name"], points, noise, level * 100, info["noisy_cd"], info["cd"],
                    configs[cd_cfg]["cd"], cd_cfg, ratio(info["cd"], configs[cd_cfg]["cd"]),
                    info["noisy_p2m"], info["p2m"], configs[p2m_cfg]["p2m"], p2m_cfg,
                    ratio(info["p2m"], configs[p2m_cfg]["p2m"])))


if __name__ == "__main__":
    main()
