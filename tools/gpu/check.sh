#!/usr/bin/env bash
# The GPU executor, measured (issue 13): on a machine with a GPU, checks wgpu
# against the CPU on real shapes and prints patches/s and points/s for 10K,
# 50K and 1M-point clouds at several batch sizes, within a 10-minute budget.
# Uses target/release/hybridpf if it is there, else the packed
# target/gpu/hybridpf.xz (tools/gpu/pack.sh; tools/gpu/env.sh finds it, the
# meshes and the Vulkan loader). Writes report.md to $OUT.
set -uo pipefail
cd "$(dirname "$0")/../.."
out=${OUT:-$(mktemp -d)}
budget=${BUDGET_S:-540}
# Smaller for a dry run on a machine without a GPU (lavapipe is very slow).
check_points=${CHECK_POINTS:-10000}
sizes=${SIZES:-10000 50000 1000000}
mkdir -p "$out" target/gpu/run
report="$out/report.md"
say() { echo "$*" | tee -a "$report"; }
left() { echo $((budget - SECONDS)); }

. tools/gpu/env.sh
work=target/gpu/run

say "# GPU executor check ($(date -u +%FT%TZ))"
say ""
say '```'
{ nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>&1 || true
  lscpu | grep -E 'Model name|^CPU\(s\)' || true
  ls /usr/share/vulkan/icd.d /etc/vulkan/icd.d 2>/dev/null || true
  echo "VK_DRIVER_FILES=${VK_DRIVER_FILES:-}"; } | tee -a "$report"
say '```'

seconds() { # seconds of one filter run; args: backend batch in out
  local t0 t1
  t0=$(date +%s.%N)
  timeout 240 "$bin" filter --backend "$1" --batch "$2" "$3" "$4" 2>"$4.log" || { echo "fail"; return; }
  t1=$(date +%s.%N)
  echo "$t1 - $t0" | bc -l | xargs printf '%.2f'
}
patches() { sed -n 's/.*over \([0-9]*\) patches.*/\1/p' "$1.log" | head -1; }

say ""
say "## wgpu against the CPU ($check_points points, 2 % noise, same input)"
say ""
say "| mesh | CPU s | wgpu s | CD(CPU out, clean) | CD(wgpu out, clean) | CD(wgpu out, CPU out) |"
say "|---|---|---|---|---|---|"
for m in pig cactus pinion holes; do
  [[ $(left) -gt 60 ]] || break
  "$bin" sample --points "$check_points" "$meshes/$m.off" "$work/$m.ply" >/dev/null
  "$bin" noise --level 0.02 "$work/$m.ply" "$work/$m.n.ply" >/dev/null
  c=$(seconds cpu 16 "$work/$m.n.ply" "$work/$m.cpu.ply")
  g=$(seconds wgpu 16 "$work/$m.n.ply" "$work/$m.wgpu.ply")
  cd_c=$("$bin" eval --filtered "$work/$m.cpu.ply" --clean "$work/$m.ply" --json 2>/dev/null | sed -n 's/.*"cd_x1e4": *\([0-9.e-]*\).*/\1/p')
  cd_g=$("$bin" eval --filtered "$work/$m.wgpu.ply" --clean "$work/$m.ply" --json 2>/dev/null | sed -n 's/.*"cd_x1e4": *\([0-9.e-]*\).*/\1/p')
  cd_x=$("$bin" eval --filtered "$work/$m.wgpu.ply" --clean "$work/$m.cpu.ply" --json 2>/dev/null | sed -n 's/.*"cd_x1e4": *\([0-9.e-]*\).*/\1/p')
  say "| $m | $c | $g | $(printf '%.3f' "${cd_c:-nan}") | $(printf '%.3f' "${cd_g:-nan}") | $(printf '%.2e' "${cd_x:-nan}") |"
done

say ""
say "## Throughput (pig, 2 % noise; whole \`hybridpf filter\` runs, estimation and stitching included)"
say ""
say "| points | backend | batch | s | patches | patches/s | points/s |"
say "|---|---|---|---|---|---|---|"
for n in $sizes; do
  "$bin" sample --points $n "$meshes/pig.off" "$work/p$n.ply" >/dev/null
  "$bin" noise --level 0.02 "$work/p$n.ply" "$work/p$n.n.ply" >/dev/null
  runs="wgpu:16 wgpu:64 wgpu:256 cpu:16"
  [[ $n == 1000000 ]] && runs="wgpu:64 wgpu:256 wgpu:1024"
  for r in $runs; do
    [[ $(left) -gt 90 ]] || { say "| $n | ${r%%:*} | ${r##*:} | skipped: budget | | | |"; continue; }
    s=$(seconds "${r%%:*}" "${r##*:}" "$work/p$n.n.ply" "$work/p$n.out.ply")
    p=$(patches "$work/p$n.out.ply")
    if [[ $s == fail ]]; then
      say "| $n | ${r%%:*} | ${r##*:} | failed: $(tail -1 "$work/p$n.out.ply.log") | | | |"
    else
      say "| $n | ${r%%:*} | ${r##*:} | $s | ${p:-?} | $(echo "${p:-0} / $s" | bc -l | xargs printf '%.1f') | $(echo "$n / $s" | bc -l | xargs printf '%.0f') |"
    fi
  done
done
say ""
say "total $SECONDS s"
