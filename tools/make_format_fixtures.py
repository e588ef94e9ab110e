"""Writes tests/fixtures/las/ and tests/fixtures/pcd/: small LAS, LAZ and PCD
files produced by real tools.

Run once (python3 tools/make_format_fixtures.py) with laspy, lazrs and open3d
(PyPI) and Debian's pcl-tools installed; the outputs are committed, so the
tests need none of these. Each file is written by the named tool's own
writer, so the round-trip tests exercise headers and bodies as they emit them.
"""

import os
import subprocess
import tempfile

import numpy as np

ROOT = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures")
LAS = os.path.join(ROOT, "las")
PCD = os.path.join(ROOT, "pcd")
os.makedirs(LAS, exist_ok=True)
os.makedirs(PCD, exist_ok=True)
rng = np.random.default_rng(2021)


def noisy_sphere(n, radius, centre):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return v * radius + rng.normal(scale=radius * 0.01, size=v.shape) + np.asarray(centre)


def las_files():
    import laspy
    import laspy.vlrs.vlrlist

    # (file, version, point format, extra bytes, compressed)
    cases = [
        ("laspy_1.2_fmt1.las", "1.2", 1, False, False),
        ("laspy_1.2_fmt3.laz", "1.2", 3, False, True),
        ("laspy_1.3_fmt3.las", "1.3", 3, False, False),
        ("laspy_1.4_fmt6.las", "1.4", 6, False, False),
        ("laspy_1.4_fmt7_extra.las", "1.4", 7, True, False),
        ("laspy_1.4_fmt7_extra.laz", "1.4", 7, True, True),
        ("laspy_1.4_fmt8.laz", "1.4", 8, False, True),
    ]
    for name, version, fmt, extra, compressed in cases:
        n = 1500
        header = laspy.LasHeader(version=version, point_format=fmt)
        if extra:
            header.add_extra_dims(
                [
                    laspy.ExtraBytesParams(name="reflectance", type=np.float32),
                    laspy.ExtraBytesParams(name="ring", type=np.uint16),
                ]
            )
        # Georeferenced: UTM-like coordinates at millimetre scale.
        header.offsets = np.array([500_000.0, 4_000_000.0, 100.0])
        header.scales = np.array([0.001, 0.001, 0.001])
        las = laspy.LasData(header)
        xyz = noisy_sphere(n, 12.5, [500_123.0, 4_000_456.0, 120.0])
        las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        las.intensity = rng.integers(0, 65535, n, dtype=np.uint16)
        las.return_number = rng.integers(1, 4, n, dtype=np.uint8)
        las.number_of_returns = np.full(n, 3, dtype=np.uint8)
        las.classification = rng.choice([1, 2, 5, 6], n).astype(np.uint8)
        las.point_source_id = np.full(n, 7, dtype=np.uint16)
        if "gps_time" in las.point_format.dimension_names:
            las.gps_time = np.sort(rng.random(n)) * 1e5
        for c in ("red", "green", "blue", "nir"):
            if c in las.point_format.dimension_names:
                setattr(las, c, rng.integers(0, 65535, n, dtype=np.uint16))
        if extra:
            las.reflectance = rng.random(n).astype(np.float32)
            las.ring = rng.integers(0, 128, n, dtype=np.uint16)
        if version == "1.4":
            las.evlrs = laspy.vlrs.vlrlist.VLRList([laspy.VLR("hybridpf", 42, "an extended VLR", b"kept as read")])
        las.write(os.path.join(LAS, name), do_compress=compressed)


def open3d_files():
    import open3d as o3d

    pts = noisy_sphere(800, 1.0, [0.0, 0.0, 0.0])
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(pts)
    pc.normals = o3d.utility.Vector3dVector(pts)
    pc.colors = o3d.utility.Vector3dVector(rng.random((len(pts), 3)))
    for name, ascii_, comp in [
        ("open3d_ascii.pcd", True, False),
        ("open3d_binary.pcd", False, False),
        ("open3d_binary_compressed.pcd", False, True),
    ]:
        o3d.io.write_point_cloud(
            os.path.join(PCD, name), pc, write_ascii=ascii_, compressed=comp
        )


def pcl_files():
    """An organized cloud (8 rings × 60 columns) with missing returns (NaN),
    intensity and a ring index, written in ascii by hand and converted to
    binary and binary_compressed by PCL's own writer."""
    rows, cols = 8, 60
    lines = []
    for r in range(rows):
        for c in range(cols):
            if rng.random() < 0.1:
                lines.append(f"nan nan nan {rng.integers(0, 255)} {r}")
                continue
            az = 2 * np.pi * c / cols
            el = -0.2 + 0.05 * r
            d = 10.0 + rng.normal(scale=0.05)
            x, y, z = d * np.cos(el) * np.cos(az), d * np.cos(el) * np.sin(az), d * np.sin(el)
            lines.append(f"{x:.6f} {y:.6f} {z:.6f} {rng.integers(0, 255)} {r}")
    header = (
        "# .PCD v0.7 - Point Cloud Data file format\n"
        "VERSION 0.7\nFIELDS x y z intensity ring\nSIZE 4 4 4 1 2\nTYPE F F F U U\n"
        f"COUNT 1 1 1 1 1\nWIDTH {cols}\nHEIGHT {rows}\nVIEWPOINT 0 0 0 1 0 0 0\n"
        f"POINTS {rows * cols}\nDATA ascii\n"
    )
    with tempfile.TemporaryDirectory() as tmp:
        src = os.path.join(tmp, "organized.pcd")
        with open(src, "w") as f:
            f.write(header + "\n".join(lines) + "\n")
        for code, name in [
            (0, "pcl_organized_ascii.pcd"),
            (1, "pcl_organized_binary.pcd"),
            (2, "pcl_organized_binary_compressed.pcd"),
        ]:
            subprocess.run(
                ["pcl_convert_pcd_ascii_binary", src, os.path.join(PCD, name), str(code)],
                check=True,
                stdout=subprocess.DEVNULL,
            )


if __name__ == "__main__":
    las_files()
    open3d_files()
    pcl_files()
