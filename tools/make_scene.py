#!/usr/bin/env python3
"""A LiDAR-like scene for the large-cloud figures: copies of noisy training
meshes (each about 10 m across, turned at random) on a grid, written as LAS
1.4 point format 6 (1 mm scale, georeferenced offset; intensity, returns,
classification, GPS time set) or LAZ, with laspy + lazrs (PyPI).

    python3 tools/make_scene.py --points 10000000 --out scene10m.las \
        [--hybridpf target/release/hybridpf] [--level 0.01]

Each mesh is sampled once (`hybridpf sample --method uniform`, then
`hybridpf noise`), 500K points per object; the copies differ by rotation
and place, so the scene is N / 500K objects.
"""

import argparse
import pathlib
import subprocess
import tempfile

import laspy
import numpy as np
from plyfile import PlyData

MESHES = ["pig", "pinion", "cactus", "helmet", "spool", "nefertiti"]
PER_OBJECT = 500_000


def sample(hybridpf, mesh, level, work):
    clean = work / f"{mesh}.clean.ply"
    noisy = work / f"{mesh}.noisy.ply"
    shared = pathlib.Path(__file__).resolve().parents[2] / "shared/data/train-meshes"
    subprocess.run([hybridpf, "sample", "--method", "uniform", "--points", str(PER_OBJECT),
                    str(shared / f"{mesh}.off"), str(clean)], check=True, capture_output=True)
    subprocess.run([hybridpf, "noise", "--level", str(level), str(clean), str(noisy)],
                   check=True, capture_output=True)
    v = PlyData.read(str(noisy))["vertex"]
    p = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    p -= p.mean(axis=0)
    p *= 5.0 / np.abs(p).max()  # about 10 m across
    return p


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--hybridpf", default="target/release/hybridpf")
    ap.add_argument("--level", type=float, default=0.01)
    ap.add_argument("--seed", type=int, default=7)
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    objects = -(-args.points // PER_OBJECT)
    with tempfile.TemporaryDirectory() as tmp:
        shapes = [sample(args.hybridpf, m, args.level, pathlib.Path(tmp)) for m in MESHES]
    side = int(np.ceil(np.sqrt(objects)))
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.001])
    header.offsets = np.array([500_000.0, 4_000_000.0, 0.0])
    n = args.points
    xyz = np.empty((n, 3), dtype=np.float64)
    klass = np.empty(n, dtype=np.uint8)
    at = 0
    for o in range(objects):
        take = min(PER_OBJECT, n - at)
        p = shapes[o % len(shapes)][:take]
        t = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(t), np.sin(t)
        rot = p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
        gx, gy = o % side, o // side
        xyz[at:at + take] = rot + [500_000.0 + 12.0 * gx, 4_000_000.0 + 12.0 * gy, 50.0]
        klass[at:at + take] = 2 if o % 3 else 6
        at += take
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    las.intensity = rng.integers(0, 65535, n, dtype=np.uint16)
    las.return_number = np.ones(n, dtype=np.uint8)
    las.number_of_returns = np.ones(n, dtype=np.uint8)
    las.classification = klass
    las.gps_time = 3.0e8 + np.arange(n) * 1e-5
    las.write(args.out)
    print(f"{args.out}: {n} points, {objects} objects")


if __name__ == "__main__":
    main()
