#!/usr/bin/env bash
# Side-by-side timing of two `hybridpf` binaries on the same clouds, one
# sitting, alternating, so that a shared machine's drift hits both alike.
#
#   tools/bench/ab.sh OLD_BIN NEW_BIN [ROUNDS] [POINTS] [LEVEL]
#
# With JET=path/to/classical_smooth (tools/classical), CGAL jet smoothing
# (k 30, one pass) runs on each cloud after the two binaries, in the same
# loop, for the ratio the speed target is stated in.
#
# Clouds: issue 17's speed-target shapes (cactus, helmet, nefertiti from
# ../shared/data/train-meshes), `hybridpf sample --points POINTS --seed 1`,
# then `hybridpf noise --level LEVEL --seed 2`; written once under
# target/ab/. Prints each binary's median wall time and every run; the
# filtered clouds stay in target/ab/ to compare (`cmp`, `hybridpf eval`).
set -euo pipefail
old=$1 new=$2 rounds=${3:-2} points=${4:-50000} level=${5:-0.02}
dir=target/ab
mkdir -p "$dir"
for m in cactus helmet nefertiti; do
  cloud=$dir/$m-$points-$level.ply
  if [ ! -f "$cloud" ]; then
    "$new" sample --points "$points" --seed 1 "../shared/data/train-meshes/$m.off" "$dir/$m-$points.ply" >/dev/null
    "$new" noise --level "$level" --seed 2 "$dir/$m-$points.ply" "$cloud" >/dev/null
  fi
done
log=$dir/times.log
: >"$log"
for _ in $(seq "$rounds"); do
  for m in cactus helmet nefertiti; do
    for bin in "$old" "$new"; do
      tag=$([ "$bin" = "$old" ] && echo old || echo new)
      start=$(date +%s.%N)
      "$bin" filter "$dir/$m-$points-$level.ply" "$dir/$m-$points-$level.$tag.ply" >/dev/null 2>&1
      end=$(date +%s.%N)
      echo "$tag $m $(echo "$end - $start" | bc)" >>"$log"
    done
    if [ -n "${JET:-}" ]; then
      start=$(date +%s.%N)
      "$JET" jet "$dir/$m-$points-$level.ply" "$dir/$m-$points-$level.jet.ply" --k 30 --passes 1 >/dev/null 2>&1
      end=$(date +%s.%N)
      echo "jet $m $(echo "$end - $start" | bc)" >>"$log"
    fi
  done
done
python3 - "$log" <<'PY'
import collections, statistics, sys
runs = collections.defaultdict(list)
for line in open(sys.argv[1]):
    tag, mesh, seconds = line.split()
    runs[tag].append(float(seconds))
    runs[tag, mesh].append(float(seconds))
tags = [t for t in ("old", "new", "jet") if runs[t]]
median = {t: statistics.median(runs[t]) for t in tags}
for tag in tags:
    v = runs[tag]
    print(f"{tag}: median {median[tag]:.2f} s over {len(v)} runs:", " ".join(f"{x:.2f}" for x in v))
print(f"new / old: {median['new'] / median['old']:.2f}")
if "jet" in median:
    print(f"old / jet: {median['old'] / median['jet']:.2f}, new / jet: {median['new'] / median['jet']:.2f}")
for mesh in ("cactus", "helmet", "nefertiti"):
    m = {t: statistics.median(runs[t, mesh]) for t in tags}
    print(mesh + ":", ", ".join(f"{t} {m[t]:.2f} s" for t in tags), f"(new / old {m['new'] / m['old']:.2f})")
PY
