"""hybridpf.Client against the real ``hybridpf serve`` (conftest.py starts it).

Clouds are small (2,000 points on a unit sphere with 1 % noise), so the
file runs in about half a minute on two busy cores.
"""

from __future__ import annotations

import ast
import logging
import pathlib
import re
import shutil
import socket
import ssl
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import hybridpf
from hybridpf import Client, ServiceError

REPO = pathlib.Path(__file__).resolve().parents[2]
KEY = "test-key-0123456789abcdef0123456789"


def has_grpc() -> bool:
    try:
        import grpc  # noqa: F401
        import google.protobuf  # noqa: F401
    except ImportError:
        return False
    return True


needs_grpc = pytest.mark.skipif(not has_grpc(), reason="grpcio and protobuf are not installed")


def read_binary_ply(path, dtype) -> np.ndarray:
    from hybridpf.client import _decode_ply

    return _decode_ply(pathlib.Path(path).read_bytes(), np.dtype(dtype))


def radial_error(points: np.ndarray) -> float:
    return float(np.abs(np.linalg.norm(points.astype(np.float64), axis=1) - 1.0).mean())


# --------------------------------------------------------------------------
# no server needed
# --------------------------------------------------------------------------


def closed_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.mark.parametrize(
    "bad, error",
    [
        (np.zeros((10, 2), np.float32), ValueError),
        (np.zeros((10, 3, 1), np.float32), ValueError),
        (np.zeros(30, np.float32), ValueError),
        (np.zeros((3,), np.float64), ValueError),
        (np.zeros((10, 3), np.int32), TypeError),
        (np.zeros((10, 3), np.float16), TypeError),
        (np.zeros((10, 3), np.complex64), TypeError),
        ([[1, 2, 3]], TypeError),  # a list of ints is an int array
    ],
)
def test_bad_points_are_refused_before_any_request(bad, error):
    # No server listens there and retries=0: a request would raise an OSError.
    client = Client(f"http://127.0.0.1:{closed_port()}", retries=0)
    with pytest.raises(error):
        client.denoise(bad)
    with pytest.raises(error):
        client.submit(bad)


def test_bad_options_are_refused_before_any_request():
    client = Client(f"http://127.0.0.1:{closed_port()}", retries=0)
    pts = np.zeros((10, 3), np.float32)
    with pytest.raises(TypeError, match="unknown option"):
        client.denoise(pts, alfa=0.5)
    with pytest.raises(ValueError, match="filter_file"):
        client.denoise(pts, emit="displacement")
    with pytest.raises(ValueError, match="classify"):
        client.denoise(pts, outliers="classify")


def test_query_names_and_values():
    from hybridpf.client import _query

    q = _query(dict(alpha=0.5, iterations=0, outliers="remove", outlier_k=12,
                    outlier_multiplier=2.5, outlier_class=18, classes=[2, 6], emit=True))
    assert q == ("alpha=0.5&iterations=0&outliers=remove&outlier_k=12&outlier_multiplier=2.5"
                 "&outlier_class=18&classes=2,6&emit=displacement")
    assert _query(dict(alpha="auto", classes="2,6", iterations=None)) == "alpha=auto&classes=2,6"


def test_connection_refused_is_retried_with_backoff(caplog):
    client = Client(f"http://127.0.0.1:{closed_port()}", retries=2, backoff=0.01, timeout=10)
    with caplog.at_level(logging.INFO, logger="hybridpf.client"):
        with pytest.raises(ConnectionRefusedError):
            client.denoise(np.zeros((10, 3), np.float32))
    assert client.retries_made == 2
    assert sum("connection refused" in r.getMessage() for r in caplog.records) == 2


def test_invalid_answers_raise_service_error():
    from hybridpf.client import _decode_ply, _encode_ply

    good = _encode_ply(np.arange(12, dtype=np.float32).reshape(4, 3))
    assert _decode_ply(good, np.dtype(np.float32)).tolist() == np.arange(12).reshape(4, 3).tolist()
    bad = [
        b"not a ply",
        good.replace(b"binary_little_endian", b"binary_big_endian"),
        good.replace(b"element vertex 4", b"element vertex 5"),
        good.replace(b"property float z", b"property float w"),
        good.replace(b"property float z\n", b"property float z\nproperty uchar red\n"),
        good[:-1],
    ]
    for body in bad:
        with pytest.raises(ServiceError) as e:
            _decode_ply(body, np.dtype(np.float32))
        assert e.value.error_type == "invalid_response"
    with pytest.raises(ServiceError):  # float data read as double
        _decode_ply(good, np.dtype(np.float64))


def test_service_error_is_a_runtime_error():
    e = ServiceError("the queue is full", status=429, error_type="queue_full", retry_after=2.0)
    assert isinstance(e, RuntimeError)
    assert (e.status, e.error_type, e.message, e.code, e.retry_after) == (
        429, "queue_full", "the queue is full", None, 2.0)
    assert "429" in str(e) and "queue_full" in str(e)


def test_grpc_target_without_grpcio_says_what_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "grpc", None)  # `import grpc` raises ImportError
    with pytest.raises(ImportError, match="pip install grpcio protobuf"):
        Client("http://127.0.0.1:8080", grpc_target="127.0.0.1:50051")


def test_public_methods_have_docstrings():
    for name in ("denoise", "filter_file", "submit", "status", "result", "delete", "info",
                 "ready", "close"):
        doc = getattr(Client, name).__doc__
        assert doc and len(doc.strip()) > 20, name
    assert Client.__doc__ and ServiceError.__doc__
    assert hybridpf.Client is hybridpf.client.Client
    assert hybridpf.ServiceError is hybridpf.client.ServiceError


def _descriptor_bytes(text: str) -> bytes:
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "AddSerializedFile":
            return node.args[0].value
    raise AssertionError("no AddSerializedFile in the generated module")


def _methods(text: str):
    return sorted(re.findall(r"'(/hybridpf\.v1\.Denoiser/\w+)',\s*request_serializer=(\S+),\s*"
                             r"response_deserializer=(\S+),", text))


def test_committed_grpc_stubs_match_the_proto(tmp_path):
    pytest.importorskip("grpc_tools")
    proto_root = REPO / "proto"
    if not (proto_root / "hybridpf" / "v1" / "denoise.proto").is_file():
        pytest.skip("the repository's proto/ is not beside these tests")
    from hybridpf._proto import _generate

    _generate.generate(str(proto_root), str(tmp_path))
    committed = pathlib.Path(_generate.__file__).parent
    for name in _generate.FILES:
        assert (committed / name).is_file(), f"{name} is not in the installed package"
    new = {n: (tmp_path / n).read_text() for n in _generate.FILES}
    old = {n: (committed / n).read_text() for n in _generate.FILES}
    version = re.compile(r"^# Protobuf Python Version: .*$", re.M)
    if version.search(new["denoise_pb2.py"]).group() == version.search(old["denoise_pb2.py"]).group():
        # The same grpcio-tools: the files must be the same, byte for byte.
        for n in _generate.FILES:
            assert new[n] == old[n], f"{n} is stale: python -m hybridpf._proto._generate"
    else:
        # Another grpcio-tools writes other boilerplate: the messages (the
        # serialized descriptor) and the service's methods must be the same.
        assert _descriptor_bytes(new["denoise_pb2.py"]) == _descriptor_bytes(old["denoise_pb2.py"])
        assert _methods(new["denoise_pb2_grpc.py"]) == _methods(old["denoise_pb2_grpc.py"])
        assert len(_methods(old["denoise_pb2_grpc.py"])) == 3
    assert "from . import denoise_pb2" in old["denoise_pb2_grpc.py"]


# --------------------------------------------------------------------------
# HTTP
# --------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_denoise_round_trip(server, cloud, dtype):
    client = Client(server.url)
    noisy = cloud.astype(dtype)
    out = client.denoise(noisy)
    assert out.dtype == np.dtype(dtype) and out.shape == noisy.shape
    assert np.isfinite(out).all()
    moved = np.linalg.norm(out.astype(np.float64) - noisy, axis=1)
    assert moved.max() > 0, "no point moved"
    assert moved.max() < 0.1, "points moved far: a shuffled or misread answer"
    # Onto the sphere: the mean distance to the surface drops (about halves).
    assert radial_error(out) < 0.75 * radial_error(noisy)
    assert client.retries_made == 0


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_denoise_equals_the_cli(server, cloud, binary, tmp_path, dtype):
    """The service and `hybridpf filter` run one engine with the same
    defaults (1000-point patches, coverage 1.5, batches of 16, 50K-point
    tiles), deterministically, so the answers are the same numbers exactly.
    docs/ does not promise this in words: it is what the shared code path
    gives (a patch's answer does not depend on the other requests' patches
    in its batch either: the 429 test checks answers under concurrency
    against a lone request's)."""
    client = Client(server.url)
    noisy = cloud.astype(dtype)
    from hybridpf.client import _encode_ply

    src, dst = tmp_path / "in.ply", tmp_path / "out.ply"
    src.write_bytes(_encode_ply(noisy))
    subprocess.run([str(binary), "filter", str(src), str(dst)], check=True,
                   capture_output=True, timeout=120)
    cli = read_binary_ply(dst, dtype)
    out = client.denoise(noisy)
    np.testing.assert_array_equal(out, cli)


def test_memory_order_and_byte_order(server, cloud):
    client = Client(server.url)
    # iterations=0 sends every point through patching and stitching
    # unchanged: the answer must be the input, bit for bit, in its order.
    wide = np.ascontiguousarray(np.hstack([cloud, cloud[:, :1]]))
    variants = {
        "fortran": np.asfortranarray(cloud),
        "strided view": wide[:, :3],
        "reversed": cloud[::-1],
        "big-endian": cloud.astype(">f4"),
        "float64 fortran": np.asfortranarray(cloud.astype(np.float64)),
    }
    for name, pts in variants.items():
        out = client.denoise(pts, iterations=0)
        assert out.flags.c_contiguous and out.dtype.isnative, name
        assert out.dtype == (np.float64 if pts.dtype.itemsize == 8 else np.float32), name
        np.testing.assert_array_equal(out, pts, err_msg=name)
    # And filtered for real, Fortran order gives the C-order answer.
    np.testing.assert_array_equal(client.denoise(np.asfortranarray(cloud)), client.denoise(cloud))


def test_service_errors_carry_status_type_and_message(server, cloud):
    client = Client(server.url)
    cases = [
        (dict(alpha=-1), "alpha"),
        (dict(iterations=33), "iterations"),
        (dict(outliers="drop"), "outliers"),
        (dict(classes=[2, 6]), "classification"),  # the array has no classes
    ]
    for options, word in cases:
        with pytest.raises(ServiceError) as e:
            client.denoise(cloud, **options)
        assert (e.value.status, e.value.error_type) == (400, "malformed_input"), options
        assert word in e.value.message, e.value.message
    with pytest.raises(ServiceError) as e:
        client.denoise(np.zeros((0, 3), np.float32))
    assert e.value.status == 400 and "empty" in e.value.message
    assert client.retries_made == 0


def test_outliers_remove_returns_fewer_rows(server, cloud):
    client = Client(server.url)
    strays = np.array([[4.0, 4.0, 4.0], [-3.0, 5.0, 0.5], [0.0, 0.0, 6.0]], np.float32)
    pts = np.vstack([cloud[:1000], strays, cloud[1000:]])
    out = client.denoise(pts, outliers="remove")
    assert len(out) < len(pts)
    assert len(out) >= len(pts) - 20
    assert np.linalg.norm(out, axis=1).max() < 1.2, "a stray is still there"


def test_filter_file_ply(server, cloud, tmp_path):
    client = Client(server.url)
    n = len(cloud)
    intensity = np.arange(n) % 251
    src = tmp_path / "scan.ply"
    header = (f"ply\nformat ascii 1.0\ncomment kept\nelement vertex {n}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar intensity\nend_header\n")
    rows = "".join(f"{x:.6f} {y:.6f} {z:.6f} {i}\n" for (x, y, z), i in zip(cloud, intensity))
    src.write_text(header + rows)
    dst = tmp_path / "out" / "scan.ply"
    dst.parent.mkdir()
    dst.write_text("an older file")
    info = client.filter_file(src, dst)
    assert info["point_count"] == n
    assert 0 < info["noise_level"] < 0.1
    assert info["content_type"] == "application/octet-stream"
    for key in ("queue_time", "inference_time", "total_time", "request_id"):
        assert key in info
    text = dst.read_text()
    assert text.startswith(header), "the header changed"
    table = np.loadtxt(text[len(header):].splitlines())
    assert table.shape == (n, 4)
    np.testing.assert_array_equal(table[:, 3], intensity)
    moved = np.linalg.norm(table[:, :3] - cloud, axis=1)
    assert 0 < moved.max() < 0.1
    assert radial_error(table[:, :3]) < 0.75 * radial_error(cloud)
    assert sorted(p.name for p in dst.parent.iterdir()) == ["scan.ply"], "a temporary file is left"

    # emit=displacement adds a property; classify adds a class property.
    disp = tmp_path / "disp.ply"
    info = client.filter_file(src, disp, emit="displacement", outliers="classify", iterations=1)
    head = disp.read_text().split("end_header\n")[0]
    assert "displacement" in head and "classification" in head
    assert info["outliers"] >= 0 and info["removed_points"] == 0


def test_filter_file_refused_leaves_no_file(server, tmp_path):
    client = Client(server.url)
    src = tmp_path / "mesh.off"
    src.write_text("OFF\n3 1 0\n")
    dst = tmp_path / "out.ply"
    with pytest.raises(ServiceError) as e:
        client.filter_file(src, dst)
    assert e.value.status == 415 and e.value.error_type == "unsupported_format"
    assert list(tmp_path.iterdir()) == [src]


def test_api_key(start_server, cloud, monkeypatch):
    monkeypatch.delenv("HYBRIDPF_API_KEY", raising=False)
    s = start_server("--api-key", KEY)
    with pytest.raises(ServiceError) as e:
        Client(s.url).denoise(cloud, iterations=0)
    assert (e.value.status, e.value.error_type) == (401, "unauthenticated")
    assert "API key" in e.value.message and "HYBRIDPF_API_KEY" in e.value.message
    with pytest.raises(ServiceError) as e:
        Client(s.url, api_key="wrong-key-0123456789abcdef").status("0" * 32)
    assert e.value.status == 401 and "refused the API key" in e.value.message
    out = Client(s.url, api_key=KEY).denoise(cloud, iterations=0)
    np.testing.assert_array_equal(out, cloud)
    monkeypatch.setenv("HYBRIDPF_API_KEY", KEY)
    client = Client(s.url)
    assert client.api_key == KEY
    assert client.info()["limits"]["max_points"] > 0
    if has_grpc():
        with pytest.raises(ServiceError) as e:
            Client(s.url, api_key="", grpc_target=s.grpc).denoise(cloud, iterations=0)
        assert (e.value.code, e.value.status) == ("UNAUTHENTICATED", 401)
        grpc_client = Client(s.url, api_key=KEY, grpc_target=s.grpc)
        np.testing.assert_array_equal(grpc_client.denoise(cloud, iterations=0), cloud)


# --------------------------------------------------------------------------
# load: 429 and Retry-After
# --------------------------------------------------------------------------

# A 2,000-point cloud has 3 seed patches (coverage 1.5 of 1000-point
# patches), is planned in 3 or 4, and is admitted on an estimate of 5. With
# room for 6 patches one such request fits, and a second one, needing 5 of
# the 2 or 3 left, is refused with 429 at once (a cloud planned in more than 6
# would be 413: never flaky, a failure).
CAPACITY = "6"


@pytest.fixture(scope="module")
def small_queue(start_server):
    return start_server("--queue-capacity-patches", CAPACITY)


def wait_until_busy(server, deadline_s: float = 30.0) -> None:
    deadline = time.monotonic() + deadline_s
    while server.metric("hybridpf_queued_patch_steps") == 0:
        assert time.monotonic() < deadline, "the first request never got admitted"
        time.sleep(0.01)


def test_429_without_retries_and_beyond_the_timeout(small_queue, make_cloud):
    pts = make_cloud(2000, seed=1)
    background = {}
    slow = threading.Thread(
        target=lambda: background.update(out=Client(small_queue.url).denoise(pts, iterations=3)))
    slow.start()
    try:
        wait_until_busy(small_queue)
        no_retries = Client(small_queue.url, retries=0)
        with pytest.raises(ServiceError) as e:
            no_retries.denoise(pts)
        assert (e.value.status, e.value.error_type) == (429, "queue_full")
        assert e.value.retry_after is not None and e.value.retry_after >= 1
        assert no_retries.retries_made == 0
        # Retry-After (at least 1 s) is beyond a 0.5 s timeout: the refusal
        # comes back at once instead of a wait that could not end in time.
        short = Client(small_queue.url, timeout=0.5, retries=5)
        started = time.monotonic()
        with pytest.raises(ServiceError) as e:
            short.denoise(pts)
        assert e.value.status == 429
        assert time.monotonic() - started < 0.5
        assert short.retries_made == 0
    finally:
        slow.join(120)
    assert background["out"].shape == pts.shape


def test_429_is_retried_with_retry_after(small_queue, make_cloud, caplog):
    pts = make_cloud(2000, seed=2)
    reference = Client(small_queue.url).denoise(pts)
    client = Client(small_queue.url, retries=30, timeout=180)
    n = 3
    barrier = threading.Barrier(n)
    results, errors = [None] * n, []

    def call(i):
        barrier.wait()
        try:
            results[i] = client.denoise(pts)
        except BaseException as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=call, args=(i,)) for i in range(n)]
    with caplog.at_level(logging.INFO, logger="hybridpf.client"):
        for t in threads:
            t.start()
        for t in threads:
            t.join(200)
    assert not errors, errors
    # Only one request fits at a time, so at least the other two were
    # refused once and retried.
    assert client.retries_made >= n - 1
    retried = [r.getMessage() for r in caplog.records if "retry" in r.getMessage()]
    assert len(retried) >= n - 1 and all("429" in m for m in retried), retried
    for out in results:
        # One request at a time: batched alone, as the reference was.
        np.testing.assert_array_equal(out, reference)


# --------------------------------------------------------------------------
# gRPC
# --------------------------------------------------------------------------


@needs_grpc
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_grpc_denoise(server, cloud, dtype):
    over_http = Client(server.url).denoise(cloud.astype(dtype))
    with Client(server.url, grpc_target=server.grpc) as client:
        out = client.denoise(cloud.astype(dtype))
        assert out.dtype == np.dtype(dtype) and out.shape == cloud.shape
        # The same engine behind both protocols.
        np.testing.assert_array_equal(out, over_http)
        np.testing.assert_array_equal(client.denoise(cloud, iterations=0), cloud)
        with pytest.raises(ServiceError) as e:
            client.denoise(cloud, iterations=33)
        assert (e.value.code, e.value.status, e.value.error_type) == (
            "INVALID_ARGUMENT", 400, "malformed_input")
        with pytest.raises(ValueError, match="gRPC"):
            client.denoise(cloud, classes=[2])


@needs_grpc
def test_grpc_outliers_remove(server, cloud):
    strays = np.array([[4.0, 4.0, 4.0], [-3.0, 5.0, 0.5]], np.float32)
    pts = np.vstack([cloud, strays])
    http = Client(server.url).denoise(pts, outliers="remove", iterations=1)
    grpc = Client(server.url, grpc_target=server.grpc).denoise(pts, outliers="remove", iterations=1)
    assert len(grpc) < len(pts)
    np.testing.assert_array_equal(grpc, http)


@needs_grpc
def test_grpc_resource_exhausted_is_retried(small_queue, make_cloud):
    pts = make_cloud(2000, seed=3)
    slow = threading.Thread(target=lambda: Client(small_queue.url).denoise(pts, iterations=3))
    slow.start()
    try:
        wait_until_busy(small_queue)
        client = Client(small_queue.url, grpc_target=small_queue.grpc, retries=0)
        with pytest.raises(ServiceError) as e:
            client.denoise(pts)
        assert e.value.code == "RESOURCE_EXHAUSTED" and e.value.status == 429
        assert e.value.retry_after is not None and e.value.retry_after >= 1
        patient = Client(small_queue.url, grpc_target=small_queue.grpc, retries=30, timeout=120)
        assert patient.denoise(pts).shape == pts.shape
        assert patient.retries_made >= 1
    finally:
        slow.join(120)


# --------------------------------------------------------------------------
# TLS
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tls_files(tmp_path_factory):
    if shutil.which("openssl") is None:
        pytest.skip("no openssl to make a certificate")
    d = tmp_path_factory.mktemp("tls")
    cert, key = d / "cert.pem", d / "key.pem"
    subprocess.run(
        ["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256",
         "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "2", "-subj", "/CN=localhost",
         "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"],
        check=True, capture_output=True, timeout=60)
    return cert, key


def test_tls_and_key(start_server, tls_files, cloud):
    cert, key = tls_files
    ctx = ssl.create_default_context(cafile=str(cert))
    s = start_server("--tls-cert", str(cert), "--tls-key", str(key), "--api-key", KEY,
                     ssl_context=ctx)
    assert s.url.startswith("https://")
    client = Client(s.url, api_key=KEY, tls_cert=cert)
    np.testing.assert_array_equal(client.denoise(cloud, iterations=0), cloud)
    with pytest.raises(ssl.SSLError):
        Client(s.url, api_key=KEY, retries=0).denoise(cloud, iterations=0)  # not trusted
    if has_grpc():
        g = Client(s.url, api_key=KEY, tls_cert=cert, grpc_target=s.grpc)
        np.testing.assert_array_equal(g.denoise(cloud, iterations=0), cloud)


# --------------------------------------------------------------------------
# jobs
# --------------------------------------------------------------------------


def test_jobs_from_an_array(server, cloud):
    client = Client(server.url, timeout=120)
    job = client.submit(cloud.astype(np.float64))
    assert re.fullmatch(r"[0-9a-f]{32}", job)
    record = client.status(job)
    assert record["id"] == job and record["state"] in ("queued", "running", "done")
    out = client.result(job, poll=0.1)
    assert out.dtype == np.float64 and out.shape == cloud.shape
    # One tile of 2,000 points: the same engine request as /filter.
    np.testing.assert_array_equal(out, client.denoise(cloud.astype(np.float64)))
    done = client.status(job)
    assert done["state"] == "done" and done["points_done"] == len(cloud)
    assert done["result_url"] == f"/v1/jobs/{job}/result"
    client.delete(job)
    with pytest.raises(ServiceError) as e:
        client.result(job)
    assert e.value.error_type == "job_cancelled"  # a deleted job says cancelled until it expires
    with pytest.raises(ServiceError) as e:
        client.status("0" * 32)
    assert (e.value.status, e.value.error_type) == (404, "not_found")


def test_jobs_from_a_file_and_cancelled(server, cloud, tmp_path):
    from hybridpf.client import _encode_ply

    client = Client(server.url, timeout=120)
    src = tmp_path / "in.ply"
    src.write_bytes(_encode_ply(cloud))
    job = client.submit(src, iterations=1)
    body = client.result(job, poll=0.1)
    assert isinstance(body, bytes)
    assert read_bytes_ply(body).shape == cloud.shape
    assert client.status(job)["query"] == "iterations=1"
    # Another client instance does not know the dtype: bytes again.
    assert Client(server.url).result(job) == body

    # Six steps of one 2,000-point tile: seconds, so still running when asked.
    slow = client.submit(cloud, iterations=6)
    with pytest.raises(ServiceError) as e:
        client.result(slow, wait=False)
    assert (e.value.status, e.value.error_type) == (409, "conflict")
    impatient = Client(server.url, timeout=0.3)
    started = time.monotonic()
    with pytest.raises(TimeoutError):
        impatient.result(slow, poll=0.05)
    assert time.monotonic() - started < 2.0
    assert client.delete(slow)["state"] == "cancelled"
    with pytest.raises(ServiceError) as e:
        client.result(slow)
    assert e.value.error_type == "job_cancelled"


def read_bytes_ply(body: bytes) -> np.ndarray:
    from hybridpf.client import _decode_ply

    return _decode_ply(body, np.dtype(np.float32))
