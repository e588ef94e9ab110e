"""Independent reference for `hybridpf eval`: Chamfer distance and P2M as
PyTorch3D computes them (chamfer_distance defaults; point_mesh_face_distance
with min_triangle_area = 0), written from the formulas with numpy/scipy and no
code shared with the Rust implementation.

    python3 tools/reference_metrics.py FILTERED.xyz CLEAN.xyz [MESH.off]

Prints JSON {"cd_x1e4": ..., "p2m_x1e4": ...}.
"""

import json
import sys

import numpy as np
from scipy.spatial import cKDTree


def normalise(points, ref):
    lo, hi = ref.min(axis=0), ref.max(axis=0)
    centre = (lo + hi) / 2
    scale = np.linalg.norm(ref - centre, axis=1).max()
    return (points - centre) / scale


def chamfer(pred, clean):
    g, r = normalise(pred, clean), normalise(clean, clean)
    d_gr, _ = cKDTree(r).query(g)
    d_rg, _ = cKDTree(g).query(r)
    return (d_gr ** 2).mean() + (d_rg ** 2).mean()


def read_off(path):
    lines = []
    with open(path) as fh:
        for line in fh:
            line = line.split("#")[0].strip()
            if line:
                lines.append(line)
    first = lines[0].split()
    if first[0].endswith("OFF"):
        rest = first[1:]
        lines = lines[1:]
    else:
        rest = []
    if not rest:
        rest, lines = lines[0].split(), lines[1:]
    nv, nf = int(rest[0]), int(rest[1])
    verts = np.array([[float(t) for t in l.split()[:3]] for l in lines[:nv]])
    tris = []
    for l in lines[nv:nv + nf]:
        t = [int(x) for x in l.split()]
        k, idx = t[0], t[1:1 + t[0]]
        for j in range(1, k - 1):
            tri = (idx[0], idx[j], idx[j + 1])
            if len(set(tri)) == 3:
                tris.append(tri)
    return verts, np.array(tris)


def seg_dist2(p, a, b):
    """Squared distance from points p (n,1,3) to segments a-b (1,m,3)."""
    ab = b - a
    t = np.clip(((p - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-300), 0, 1)
    q = a + t[..., None] * ab
    return ((p - q) ** 2).sum(-1)


def point_face_dist2(p, v0, v1, v2):
    """(n, m) squared distances, PyTorch3D's rule: projection inside the
    triangle -> distance to the plane, otherwise the nearest edge."""
    p = p[:, None, :]
    n = np.cross(v1 - v0, v2 - v0)
    nn = np.linalg.norm(n, axis=-1)
    unit = n / np.maximum(nn, 1e-300)[..., None]
    dist = ((p - v0) * unit).sum(-1)
    proj = p - dist[..., None] * unit
    # Barycentric coordinates of the projection by sub-triangle areas.
    def area(a, b, c):
        return (np.cross(b - a, c - a) * unit).sum(-1)
    total = np.maximum(nn, 1e-300)
    w0 = area(proj, v1, v2) / total
    w1 = area(v0, proj, v2) / total
    w2 = area(v0, v1, proj) / total
    inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (nn > 0)
    edges = np.minimum(np.minimum(seg_dist2(p, v0, v1), seg_dist2(p, v1, v2)), seg_dist2(p, v2, v0))
    return np.where(inside, dist ** 2, edges)


def p2m(pred, verts, tris):
    v = normalise(verts, verts)
    p = normalise(pred, verts)
    v0, v1, v2 = v[tris[:, 0]][None], v[tris[:, 1]][None], v[tris[:, 2]][None]
    point_min = np.full(len(p), np.inf)
    face_min = np.full(len(tris), np.inf)
    for s in range(0, len(p), 256):
        d = point_face_dist2(p[s:s + 256], v0, v1, v2)
        point_min[s:s + 256] = d.min(axis=1)
        face_min = np.minimum(face_min, d.min(axis=0))
    return point_min.mean() + face_min.mean()


def main():
    pred = np.loadtxt(sys.argv[1], ndmin=2)
    clean = np.loadtxt(sys.argv[2], ndmin=2)
    out = {"cd_x1e4": chamfer(pred, clean) * 1e4, "p2m_x1e4": None}
    if len(sys.argv) > 3:
        verts, tris = read_off(sys.argv[3])
        out["p2m_x1e4"] = p2m(pred, verts, tris) * 1e4
    print(json.dumps(out))


if __name__ == "__main__":
    main()
