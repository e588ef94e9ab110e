"""In-process `hybridpf.denoise` and `hybridpf.filter_file` against the
`hybridpf filter` binary on the same 50K-point file, in one sitting,
interleaved; prints the median wall time of each.

    python python/benchmarks/denoise_50k.py [--runs 5] [--binary target/release/hybridpf]

The cloud is sampled from a validation mesh with 2 % noise by the CLI's own
`sample` and `noise`. `denoise` is timed on the array alone (no file
reading or writing); `filter_file` and the binary read and write the file.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import subprocess
import tempfile
import time

import hybridpf

REPO = pathlib.Path(__file__).resolve().parents[2]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--binary", default=str(REPO / "target/release/hybridpf"))
    parser.add_argument("--mesh", default=str(REPO.parent / "shared/data/train-meshes/nefertiti.off"))
    parser.add_argument("--points", type=int, default=50_000)
    args = parser.parse_args()
    env = {k: v for k, v in os.environ.items() if not k.startswith("HYBRIDPF_")}
    with tempfile.TemporaryDirectory() as tmp:
        clean, noisy = f"{tmp}/clean.ply", f"{tmp}/noisy.ply"
        run = lambda *a: subprocess.run([args.binary, *a], check=True, env=env, capture_output=True)
        run("sample", args.mesh, clean, "--points", str(args.points))
        run("noise", clean, noisy, "--level", "0.02")
        points = hybridpf.read(noisy).xyz.astype("float32")
        times = {"hybridpf filter (binary)": [], "hybridpf.filter_file": [], "hybridpf.denoise": []}
        for _ in range(args.runs):
            t = time.perf_counter()
            run("filter", noisy, f"{tmp}/cli.ply")
            times["hybridpf filter (binary)"].append(time.perf_counter() - t)
            t = time.perf_counter()
            hybridpf.filter_file(noisy, f"{tmp}/py.ply")
            times["hybridpf.filter_file"].append(time.perf_counter() - t)
            t = time.perf_counter()
            hybridpf.denoise(points)
            times["hybridpf.denoise"].append(time.perf_counter() - t)
        same = pathlib.Path(f"{tmp}/cli.ply").read_bytes() == pathlib.Path(f"{tmp}/py.ply").read_bytes()
    base = statistics.median(times["hybridpf filter (binary)"])
    print(f"{args.points} points, {pathlib.Path(args.mesh).stem}, 2 % noise, {args.runs} runs each, interleaved")
    for name, ts in times.items():
        m = statistics.median(ts)
        print(f"  {name:26s} median {m:6.2f} s  ({m / base:.3f}x the binary)  runs: "
              + " ".join(f"{x:.2f}" for x in ts))
    print(f"  filter_file output identical to the binary's: {same}")


if __name__ == "__main__":
    main()
