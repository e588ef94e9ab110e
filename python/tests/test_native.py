"""The in-process package: the CLI's results from Python, files in and out,
and every bad input raising its documented exception."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest

import hybridpf
from conftest import sphere

try:
    import laspy
except ImportError:  # the LAS comparisons are skipped
    laspy = None


def torus(n: int, noise: float, seed: int = 1) -> np.ndarray:
    """Points on a torus (radii 1 and 0.35) with Gaussian noise of `noise` × its bounding radius."""
    rng = np.random.default_rng(seed)
    u, v = rng.uniform(0, 2 * np.pi, (2, n))
    r = 1.0 + 0.35 * np.cos(v)
    p = np.stack([r * np.cos(u), r * np.sin(u), 0.35 * np.sin(v)], axis=1)
    return p + rng.normal(scale=noise * 1.35, size=p.shape)


def cli_filter(binary, src, dst, *flags):
    env = {k: v for k, v in os.environ.items() if not k.startswith("HYBRIDPF_")}
    subprocess.run([str(binary), "filter", str(src), str(dst), *flags], check=True, env=env,
                   capture_output=True)


# --- the CLI's result ------------------------------------------------------

@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_denoise_is_the_cli_result(binary, tmp_path, dtype):
    points = torus(3000, 0.01).astype(dtype)
    src, dst = tmp_path / "in.ply", tmp_path / "out.ply"
    hybridpf.write(src, points)
    cli_filter(binary, src, dst)
    expected = hybridpf.read(dst).xyz.astype(dtype)
    got = hybridpf.denoise(points)
    assert got.dtype == dtype and got.shape == points.shape
    # Same code, same input: equal to the file's precision.
    np.testing.assert_array_equal(got, expected)
    assert np.abs(got - points).max() > 0, "the points moved"


def test_filter_file_writes_the_cli_bytes(binary, tmp_path):
    src = tmp_path / "in.ply"
    hybridpf.write(src, torus(2500, 0.02))
    cli_filter(binary, src, tmp_path / "cli.ply", "--alpha", "0.5", "--iterations", "1")
    hybridpf.filter_file(src, tmp_path / "py.ply", alpha=0.5, iterations=1)
    assert (tmp_path / "py.ply").read_bytes() == (tmp_path / "cli.ply").read_bytes()


def test_options_reach_the_filter():
    points = torus(2000, 0.01)
    assert np.array_equal(hybridpf.denoise(points, iterations=0), points)
    one = hybridpf.denoise(points, alpha=0.3, iterations=1)
    two = hybridpf.denoise(points, alpha=0.3, iterations=2)
    assert not np.array_equal(one, two)


def test_memory_order_and_views_give_the_same_result():
    points = torus(2000, 0.01)
    c = hybridpf.denoise(np.ascontiguousarray(points))
    np.testing.assert_array_equal(hybridpf.denoise(np.asfortranarray(points)), c)
    wide = np.zeros((2000, 6))
    wide[:, ::2] = points
    np.testing.assert_array_equal(hybridpf.denoise(wide[:, ::2]), c)
    np.testing.assert_array_equal(hybridpf.denoise(points.astype(">f8")), c)


def test_rows_that_are_not_finite_stay_where_they_are():
    points = torus(2000, 0.01)
    points[[5, 700]] = [np.nan, 0.0, 0.0]
    points[9] = [np.inf, 1.0, 2.0]
    out = hybridpf.denoise(points)
    assert np.isnan(out[5, 0]) and np.isnan(out[700, 0]) and np.isinf(out[9, 0])
    np.testing.assert_array_equal(out[[5, 9, 700], 1:], points[[5, 9, 700], 1:])
    finite = np.isfinite(points).all(axis=1)
    assert np.isfinite(out[finite]).all()


def test_outliers_remove_returns_the_inliers():
    points = torus(3000, 0.005)
    strays = np.random.default_rng(3).uniform(-3, 3, (30, 3))
    out = hybridpf.denoise(np.vstack([points, strays]), outliers="remove")
    assert 3000 - 100 < len(out) < 3030


def test_progress_is_reported_and_notes_logged(caplog):
    calls = []
    with caplog.at_level(logging.INFO, logger="hybridpf"):
        hybridpf.denoise(torus(3000, 0.01), progress=lambda done, total: calls.append((done, total)))
    assert calls and calls[-1][0] == calls[-1][1] > 0
    assert all(a[0] <= b[0] for a, b in zip(calls, calls[1:]))
    assert any("estimated noise" in r.getMessage() for r in caplog.records)


def test_an_exception_in_the_progress_callback_stops_the_run():
    def fail(done, total):
        raise ZeroDivisionError("from the callback")

    with pytest.raises(ZeroDivisionError, match="from the callback"):
        hybridpf.denoise(torus(3000, 0.01), progress=fail)


def test_the_gil_is_released_while_the_network_runs():
    ticks = 0
    done = threading.Event()

    def run():
        hybridpf.denoise(torus(6000, 0.01))
        done.set()

    worker = threading.Thread(target=run)
    worker.start()
    started = time.monotonic()
    while not done.is_set():
        ticks += 1
        time.sleep(0.001)
    worker.join()
    elapsed = time.monotonic() - started
    # A held GIL would starve this loop for the whole run.
    assert ticks > 0.3 * elapsed / 0.001 * 0.1, (ticks, elapsed)


def test_ctrl_c_interrupts_a_run(tmp_path):
    script = textwrap.dedent(
        """
        import sys, numpy as np, hybridpf
        rng = np.random.default_rng(0)
        points = rng.normal(size=(60000, 3))
        print("start", flush=True)
        try:
            hybridpf.denoise(points)
        except KeyboardInterrupt:
            print("interrupted", flush=True)
            sys.exit(3)
        print("finished", flush=True)
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "start"
    time.sleep(3.0)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=120)
    assert proc.returncode == 3, out
    assert "interrupted" in out
    assert time.monotonic() - sent < 60


# --- bad input -------------------------------------------------------------

@pytest.mark.parametrize("bad", [np.zeros((10, 2)), np.zeros(30), np.zeros((2, 3, 3))])
def test_wrong_shapes_are_value_errors(bad):
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        hybridpf.denoise(bad)


@pytest.mark.parametrize("bad", [np.zeros((10, 3), dtype=np.int64), np.zeros((10, 3), dtype=bool),
                                 np.zeros((10, 3), dtype=np.float16), np.array([["a", "b", "c"]])])
def test_wrong_dtypes_are_type_errors(bad):
    with pytest.raises(TypeError, match="float32 or float64"):
        hybridpf.denoise(bad)


def test_bad_options():
    points = torus(500, 0.01)
    with pytest.raises(TypeError):
        hybridpf.denoise(points, nonsense=1)
    with pytest.raises(TypeError):
        hybridpf.filter_file("a.ply", "b.ply", nonsense=1)
    for options in [dict(alpha=-1), dict(alpha="fast"), dict(outliers="drop"), dict(patch_size=0),
                    dict(coverage=float("nan")), dict(backend="cuda"), dict(outliers="classify")]:
        with pytest.raises(ValueError):
            hybridpf.denoise(points, **options)
    with pytest.raises(TypeError):
        hybridpf.denoise(points, progress=3)


def test_tiny_and_empty_clouds_do_not_crash():
    for n in [0, 1, 5, 40]:
        points = torus(max(n, 1), 0.01)[:n]
        try:
            out = hybridpf.denoise(points)
        except ValueError:
            continue
        assert out.shape == points.shape


def test_files_that_cannot_be_read(tmp_path):
    with pytest.raises(FileNotFoundError):
        hybridpf.read(tmp_path / "missing.ply")
    with pytest.raises(FileNotFoundError):
        hybridpf.filter_file(tmp_path / "missing.ply", tmp_path / "out.ply")
    junk = tmp_path / "junk.ply"
    junk.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999999\nend_header\n")
    with pytest.raises(ValueError):
        hybridpf.read(junk)
    (tmp_path / "noise.bin").write_bytes(os.urandom(4096))
    with pytest.raises(ValueError):
        hybridpf.read(tmp_path / "noise.bin")
    with pytest.raises(ValueError):
        hybridpf.read(junk, format="tiff")


def test_corrupt_files_raise_and_never_crash(tmp_path):
    """Every file truncated or with bytes flipped either reads or raises
    ValueError: the readers are the CLI's (fuzzed in fuzz/), this checks
    that nothing of theirs reaches Python as a crash."""
    sources = [_ply_with_fields(tmp_path)]
    hybridpf.write(tmp_path / "ascii.ply", torus(50, 0.01), encoding="ascii")
    sources.append(tmp_path / "ascii.ply")
    pcd = tmp_path / "a.pcd"
    pcd.write_text("VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\n"
                   "HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n")
    sources.append(pcd)
    if laspy is not None:
        sources.append(_las(tmp_path))
    rng = np.random.default_rng(11)
    for source in sources:
        data = source.read_bytes()
        for trial in range(40):
            broken = bytearray(data)
            if trial % 2:
                broken = broken[: rng.integers(0, len(broken))]
            else:
                for at in rng.integers(0, len(broken), 1 + trial % 7):
                    broken[at] ^= 1 << int(rng.integers(0, 8))
            path = tmp_path / f"broken{source.suffix}"
            path.write_bytes(bytes(broken))
            try:
                cloud = hybridpf.read(path)
            except ValueError:
                continue
            assert cloud.xyz.shape == (len(cloud), 3)


def test_write_refuses_what_it_cannot_hold(tmp_path):
    with pytest.raises(ValueError):
        hybridpf.write(tmp_path / "a.ply", np.array([[np.nan, 0, 0]]))
    with pytest.raises(ValueError):
        hybridpf.write(tmp_path / "a.las", np.zeros((3, 3)))
    with pytest.raises(ValueError):
        hybridpf.write(tmp_path / "a.ply", np.zeros((3, 3)), encoding="utf8")
    cloud = hybridpf.read(_ply_with_fields(tmp_path))
    with pytest.raises(ValueError):
        cloud.xyz = np.zeros((2, 3))


# --- files -----------------------------------------------------------------

def _ply_with_fields(tmp_path):
    path = tmp_path / "fields.ply"
    header = (
        "ply\nformat binary_little_endian 1.0\nelement vertex 3\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar intensity\nproperty short label\nproperty double t\nend_header\n"
    )
    rows = np.zeros(3, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "u1"),
                              ("label", "<i2"), ("t", "<f8")])
    rows["x"] = [1, 2, 3]
    rows["intensity"] = [7, 8, 255]
    rows["label"] = [-1, 0, 300]
    rows["t"] = [0.5, 1.5, 2.5]
    path.write_bytes(header.encode() + rows.tobytes())
    return path


def test_ply_fields_and_round_trip(tmp_path):
    path = _ply_with_fields(tmp_path)
    cloud = hybridpf.read(path)
    assert cloud.format == "ply" and len(cloud) == 3
    assert cloud.xyz.dtype == np.float64 and cloud.xyz[:, 0].tolist() == [1, 2, 3]
    assert cloud.fields["intensity"].dtype == np.uint8
    assert cloud.fields["intensity"].tolist() == [7, 8, 255]
    assert cloud.fields["label"].tolist() == [-1, 0, 300]
    assert cloud.fields["t"].tolist() == [0.5, 1.5, 2.5]
    hybridpf.write(tmp_path / "same.ply", cloud)
    assert (tmp_path / "same.ply").read_bytes() == path.read_bytes()
    cloud.xyz[:, 1] += 10
    hybridpf.write(tmp_path / "moved.ply", cloud, encoding="ascii")
    again = hybridpf.read(tmp_path / "moved.ply")
    assert again.xyz[:, 1].tolist() == [10, 10, 10]
    assert again.fields["label"].tolist() == [-1, 0, 300]


def test_pcd_rows_without_a_return(tmp_path):
    path = tmp_path / "organized.pcd"
    path.write_text(
        "VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 2\nTYPE F F F U\nCOUNT 1 1 1 1\n"
        "WIDTH 2\nHEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n"
        "1 2 3 10\nnan nan nan 11\n4 5 6 12\n7 8 9 13\n"
    )
    cloud = hybridpf.read(path)
    assert len(cloud) == 4 and np.isnan(cloud.xyz[1]).all()
    assert cloud.fields["intensity"].tolist() == [10, 11, 12, 13]
    cloud.xyz[0] = [0.5, 0.5, 0.5]
    hybridpf.write(tmp_path / "out.pcd", cloud)
    again = hybridpf.read(tmp_path / "out.pcd")
    assert again.xyz[0].tolist() == [0.5, 0.5, 0.5] and np.isnan(again.xyz[1]).all()
    cloud.xyz[1] = [1, 1, 1]
    with pytest.raises(ValueError):
        hybridpf.write(tmp_path / "bad.pcd", cloud)


needs_laspy = pytest.mark.skipif(laspy is None, reason="laspy is not installed (pip install laspy)")


def _las(tmp_path, point_format=3):
    rng = np.random.default_rng(5)
    header = laspy.LasHeader(point_format=point_format, version="1.4" if point_format >= 6 else "1.2")
    header.scales = [0.001, 0.001, 0.001]
    header.offsets = [512000.0, 4100000.0, 100.0]
    las = laspy.LasData(header)
    n = 4000
    p = torus(n, 0.005) * 20 + [512100.0, 4100100.0, 120.0]
    las.x, las.y, las.z = p[:, 0], p[:, 1], p[:, 2]
    las.intensity = rng.integers(0, 65535, n, dtype=np.uint16)
    las.classification = rng.integers(0, 20, n, dtype=np.uint8)
    las.return_number = rng.integers(1, 4, n, dtype=np.uint8)
    las.gps_time = rng.uniform(0, 1e6, n)
    if point_format in (3, 7):
        las.red = rng.integers(0, 65535, n, dtype=np.uint16)
    path = tmp_path / f"scan{point_format}.las"
    las.write(path)
    return path


@needs_laspy
@pytest.mark.parametrize("point_format", [1, 3, 6, 7])
def test_las_coordinates_and_fields_equal_laspys(tmp_path, point_format):
    path = _las(tmp_path, point_format)
    theirs = laspy.read(path)
    ours = hybridpf.read(path)
    assert ours.format == "las"
    np.testing.assert_array_equal(ours.xyz, np.stack([theirs.x, theirs.y, theirs.z], axis=1))
    names = ["intensity", "classification", "return_number", "number_of_returns", "gps_time",
             "user_data", "point_source_id", "synthetic", "key_point", "withheld"]
    names += ["red", "green", "blue"] if point_format in (3, 7) else []
    names += ["overlap", "scanner_channel", "scan_angle"] if point_format >= 6 else ["scan_angle_rank"]
    for name in names:
        np.testing.assert_array_equal(ours.fields[name], np.asarray(theirs[name]), err_msg=name)
    hybridpf.write(tmp_path / "same.las", ours)
    assert (tmp_path / "same.las").read_bytes() == path.read_bytes()


@needs_laspy
def test_las_filtered_in_place_matches_filter_file(tmp_path):
    path = _las(tmp_path)
    cloud = hybridpf.read(path)
    cloud.xyz = hybridpf.denoise(cloud.xyz)
    hybridpf.write(tmp_path / "py.las", cloud)
    hybridpf.filter_file(path, tmp_path / "cli.las")
    assert (tmp_path / "py.las").read_bytes() == (tmp_path / "cli.las").read_bytes()
    moved = laspy.read(tmp_path / "py.las")
    np.testing.assert_array_equal(np.asarray(moved.intensity), np.asarray(laspy.read(path).intensity))


# --- noise and pictures ----------------------------------------------------

def test_estimate_noise():
    rng = np.random.default_rng(3)
    for estimator in [None, "learned", "residual"]:
        for level in [0.005, 0.02]:
            # Gaussian noise of σ = level on every coordinate (the level's meaning).
            noisy = sphere(8000, noise=0.0, dtype=np.float64) + level * rng.normal(size=(8000, 3))
            est = hybridpf.estimate_noise(noisy, estimator=estimator)
            assert 0.6 * level < est < 1.5 * level, (estimator, level, est)
        seeds, levels = hybridpf.estimate_noise(
            sphere(8000, noise=0.01), per_patch=True, estimator=estimator
        )
        assert seeds.shape == (len(levels), 3) and len(levels) > 1
        assert np.all(levels > 0)
        with pytest.raises(ValueError):
            hybridpf.estimate_noise(np.zeros((5, 3)), estimator=estimator)
        with pytest.raises(ValueError):
            hybridpf.estimate_noise(np.full((50, 3), np.nan), estimator=estimator)
    # A clean cloud reads as clean to the learned estimator.
    assert hybridpf.estimate_noise(sphere(8000, noise=0.0)) < 0.001
    # A cloud smaller than a patch: the residual estimate, as the filter
    # takes it; the learned one cannot read it.
    small = sphere(600, noise=0.0, dtype=np.float64) + 0.01 * rng.normal(size=(600, 3))
    assert hybridpf.estimate_noise(small) == hybridpf.estimate_noise(small, estimator="residual")
    with pytest.raises(ValueError):
        hybridpf.estimate_noise(small, estimator="learned")
    with pytest.raises(ValueError):
        hybridpf.estimate_noise(sphere(100, noise=0.01), estimator="guess")


def test_render_is_a_png(tmp_path):
    before = torus(2000, 0.01)
    after = hybridpf.denoise(before)
    image = hybridpf.render(before, after, size=(120, 100), path=tmp_path / "a.png")
    assert image._repr_png_().startswith(b"\x89PNG\r\n\x1a\n")
    assert (tmp_path / "a.png").read_bytes() == image.png
    single = hybridpf.render(before, azimuth=-30, elevation=10, size="64x64")
    assert single.png.startswith(b"\x89PNG")
    with pytest.raises(ValueError):
        hybridpf.render(before, after[:10])
    with pytest.raises(ValueError):
        hybridpf.render(before, size="1x1")


def test_model_info():
    info = hybridpf.model_info()
    assert info["architecture"] == "hybridpf"
    assert hybridpf.__version__
