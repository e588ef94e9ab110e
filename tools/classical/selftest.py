#!/usr/bin/env python3
"""Self-test for classical_smooth (reference tool only).

Makes a test cell in DIR -- an icosphere mesh (OFF), N points sampled on its
triangles (clean) and the same points with Gaussian noise (noisy, ascii PLY),
plus NAME.json {"mesh": ...} -- then runs every method of classical_smooth on
the noisy cloud and checks that

  * the output has exactly the input's number of points,
  * the order is kept: the per-point error |out_i - clean_i| goes down (a
    reordered output would make it explode),
  * the Chamfer distance to the clean cloud (computed here with numpy, on the
    cloud normalised to the clean cloud's bounding sphere like hybridpf eval)
    is lower than the noisy input's.

    python3 tools/classical/selftest.py --dir /tmp/cells [--points 5000] [--noise 0.01]
        [--mesh some.off] [--tool target/classical/classical_smooth] [--make-only]

Needs numpy. Exit status 0 when every check passes.
"""

import argparse
import json
import os
import re
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
DEFAULT_TOOL = os.path.join(ROOT, "target", "classical", "classical_smooth")


def icosphere(level):
    t = (1 + 5 ** 0.5) / 2
    v = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0), (0, -1, t), (0, 1, t),
         (0, -1, -t), (0, 1, -t), (t, 0, -1), (t, 0, 1), (-t, 0, -1), (-t, 0, 1)]
    f = [(0, 11, 5), (0, 5, 1), (0, 1, 7), (0, 7, 10), (0, 10, 11), (1, 5, 9), (5, 11, 4),
         (11, 10, 2), (10, 7, 6), (7, 1, 8), (3, 9, 4), (3, 4, 2), (3, 2, 6), (3, 6, 8),
         (3, 8, 9), (4, 9, 5), (2, 4, 11), (6, 2, 10), (8, 6, 7), (9, 8, 1)]
    verts = [np.array(p, float) / np.linalg.norm(p) for p in v]
    for _ in range(level):
        cache, nf = {}, []

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                m = verts[a] + verts[b]
                verts.append(m / np.linalg.norm(m))
                cache[key] = len(verts) - 1
            return cache[key]

        for a, b, c in f:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
        f = nf
    return np.array(verts), np.array(f)


def read_off(path):
    """OFF/COFF/NOFF reader: comment lines, counts on the keyword line, extra
    per-vertex values and polygons (fanned into triangles) are allowed."""
    lines = []
    with open(path) as fh:
        for line in fh:
            line = line.split("#")[0].strip()
            if line:
                lines.append(line)
    first = lines[0].split()
    body = lines
    if first[0].endswith("OFF"):
        body = ([" ".join(first[1:])] if len(first) > 1 else []) + lines[1:]
    nv, nf = (int(x) for x in body[0].split()[:2])
    verts = np.array([[float(x) for x in l.split()[:3]] for l in body[1:1 + nv]])
    tris = []
    for l in body[1 + nv:1 + nv + nf]:
        t = [int(x) for x in l.split()]
        k, idx = t[0], t[1:1 + t[0]]
        for j in range(1, k - 1):
            tris.append((idx[0], idx[j], idx[j + 1]))
    return verts, np.array(tris)


def write_off(path, verts, faces):
    with open(path, "w") as fh:
        fh.write("OFF\n%d %d 0\n" % (len(verts), len(faces)))
        for p in verts:
            fh.write("%.17g %.17g %.17g\n" % tuple(p))
        for a, b, c in faces:
            fh.write("3 %d %d %d\n" % (a, b, c))


def sample_mesh(verts, faces, n, rng):
    a, b, c = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    tri = rng.choice(len(faces), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    return a[tri] + u[:, None] * (b[tri] - a[tri]) + v[:, None] * (c[tri] - a[tri])


def write_ascii_ply(path, pts):
    with open(path, "w") as fh:
        fh.write("ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\nproperty float y\n"
                 "property float z\nend_header\n" % len(pts))
        for p in pts:
            fh.write("%.8g %.8g %.8g\n" % tuple(p))


def read_ply_f64(path):
    """Reads classical_smooth's output (binary LE, double x y z, vertex only)."""
    with open(path, "rb") as fh:
        data = fh.read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    assert "format binary_little_endian 1.0" in header, header
    assert re.search(r"property double x\nproperty double y\nproperty double z\nend_header", header), header
    n = int(re.search(r"element vertex (\d+)", header).group(1))
    body = np.frombuffer(data[end:], dtype="<f8")
    assert body.size == 3 * n, (body.size, n)
    return body.reshape(n, 3)


def read_ascii_ply(path):
    with open(path) as fh:
        lines = fh.read().split("\n")
    end = lines.index("end_header")
    return np.array([[float(x) for x in l.split()[:3]] for l in lines[end + 1:] if l.strip()])


def nn_sq(a, b, chunk=1024):
    out = np.empty(len(a))
    bb = (b ** 2).sum(1)
    for i in range(0, len(a), chunk):
        q = a[i:i + chunk]
        d = (q ** 2).sum(1)[:, None] + bb[None, :] - 2 * q @ b.T
        out[i:i + chunk] = np.maximum(d.min(1), 0)
    return out


def chamfer(pred, clean):
    lo, hi = clean.min(0), clean.max(0)
    centre = (lo + hi) / 2
    scale = np.linalg.norm(clean - centre, axis=1).max()
    g, r = (pred - centre) / scale, (clean - centre) / scale
    return nn_sq(g, r).mean() + nn_sq(r, g).mean()


def make_cell(args):
    os.makedirs(args.dir, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    name = args.name
    if args.mesh:
        mesh_path = os.path.abspath(args.mesh)
        verts, faces = read_off(mesh_path)
    else:
        verts, faces = icosphere(4)
        mesh_path = os.path.abspath(os.path.join(args.dir, name + ".off"))
        write_off(mesh_path, verts, faces)
    clean = sample_mesh(verts, faces, args.points, rng)
    radius = np.linalg.norm(clean - (clean.min(0) + clean.max(0)) / 2, axis=1).max()
    noisy = clean + rng.normal(scale=args.noise * radius, size=clean.shape)
    write_ascii_ply(os.path.join(args.dir, name + ".clean.ply"), clean)
    write_ascii_ply(os.path.join(args.dir, name + ".noisy.ply"), noisy)
    with open(os.path.join(args.dir, name + ".json"), "w") as fh:
        json.dump({"mesh": mesh_path, "points": args.points, "noise": args.noise, "seed": args.seed}, fh, indent=1)
    print("cell %s in %s: %d points, noise %.3g x radius, mesh %s" % (name, args.dir, args.points, args.noise, mesh_path))


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dir", required=True)
    ap.add_argument("--name", default="sphere")
    ap.add_argument("--points", type=int, default=5000)
    ap.add_argument("--noise", type=float, default=0.01, help="Gaussian sigma as a fraction of the bounding radius")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--mesh", help="OFF mesh to sample instead of the generated icosphere")
    ap.add_argument("--tool", default=DEFAULT_TOOL)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--make-only", action="store_true")
    args = ap.parse_args()

    make_cell(args)
    if args.make_only:
        return 0
    clean = read_ascii_ply(os.path.join(args.dir, args.name + ".clean.ply"))
    noisy_path = os.path.join(args.dir, args.name + ".noisy.ply")
    noisy = read_ascii_ply(noisy_path)
    cd0 = chamfer(noisy, clean)
    err0 = np.linalg.norm(noisy - clean, axis=1).mean()
    print("%-32s CDx1e4 %8.4f  mean|p_i-clean_i| %.5f" % ("noisy input", cd0 * 1e4, err0))
    runs = [("jet", ["--k", "30", "--passes", "1"]), ("jet", ["--k", "60", "--passes", "2"]),
            ("bilateral", ["--k", "30", "--sharpness", "25", "--passes", "1"]),
            ("bilateral", ["--k", "30", "--sharpness", "25", "--passes", "3"]),
            ("mls", ["--radius-mult", "3"]), ("mls", ["--radius-mult", "5"]), ("mls", ["--radius-mult", "8"])]
    failed = 0
    out_path = os.path.join(args.dir, "selftest.out.ply")
    for method, opts in runs:
        label = method + " " + " ".join(opts)
        cmd = ["nice", "-n", "19", args.tool, method, noisy_path, out_path] + opts + ["--threads", str(args.threads)]
        t = time.time()
        p = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.time() - t
        if p.returncode != 0:
            print("%-32s FAILED (exit %d): %s" % (label, p.returncode, p.stderr.strip()))
            failed += 1
            continue
        m = re.search(r"elapsed_s=([0-9.eE+-]+)", p.stderr)
        out = read_ply_f64(out_path)
        os.remove(out_path)
        problems = []
        if out.shape != noisy.shape:
            problems.append("point count %d != %d" % (len(out), len(noisy)))
        else:
            err = np.linalg.norm(out - clean, axis=1).mean()
            cd = chamfer(out, clean)
            if not err < err0:
                problems.append("per-point error did not drop (order lost?)")
            if not cd < cd0:
                problems.append("CD did not drop")
        extra = " ".join(l for l in p.stderr.splitlines() if l.startswith("mls:"))
        status = "ok" if not problems else "FAIL: " + "; ".join(problems)
        failed += bool(problems)
        if out.shape == noisy.shape:
            print("%-32s CDx1e4 %8.4f  mean|p_i-clean_i| %.5f  smooth %.3fs (wall %.2fs)  %s %s"
                  % (label, cd * 1e4, err, float(m.group(1)) if m else float("nan"), wall, status, extra))
        else:
            print("%-32s %s" % (label, status))
    print("%d passed, %d failed" % (len(runs) - failed, failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
