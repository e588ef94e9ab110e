"""Fixtures: the real ``hybridpf serve`` on ephemeral ports.

The binary is ``$HYBRIDPF_BIN``, else ``<repo>/target/release/hybridpf``
(``cargo build --release``). Without it the tests that need a server are
skipped, unless ``HYBRIDPF_BIN`` was set, in which case they fail.

As ``tests/support/server.rs`` does, a server is started with ``--http
127.0.0.1:0 --grpc 127.0.0.1:0``, its first stdout line (``listening
http=ADDR grpc=ADDR``) gives the addresses, and it is ready once ``GET
/readyz`` answers 200. Each server spools jobs to its own temporary
directory, so no job of an earlier run is resumed into a test.
"""

from __future__ import annotations

import os
import pathlib
import queue
import signal
import subprocess
import threading
import time
import urllib.error
import urllib.request
from typing import Dict, List, Optional

import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[2]
STARTUP_S = 60.0


def hybridpf_bin() -> Optional[pathlib.Path]:
    explicit = os.environ.get("HYBRIDPF_BIN")
    path = pathlib.Path(explicit) if explicit else REPO / "target" / "release" / "hybridpf"
    if path.is_file() and os.access(path, os.X_OK):
        return path
    if explicit:
        pytest.fail(f"HYBRIDPF_BIN={explicit} is not an executable file")
    return None


class Server:
    """One ``hybridpf serve`` process; ``url`` is its HTTP base URL,
    ``grpc`` its gRPC ``host:port``."""

    def __init__(self, binary: pathlib.Path, args: List[str], workdir: pathlib.Path,
                 env: Optional[Dict[str, str]] = None) -> None:
        workdir.mkdir(parents=True, exist_ok=True)
        self.log_path = workdir / "server.log"
        self.args = args
        full_env = dict(os.environ)
        full_env.setdefault("RUST_LOG", "warn")
        # A key in the environment would be read by `serve` (HYBRIDPF_API_KEY).
        for var in ("HYBRIDPF_API_KEY", "HYBRIDPF_API_KEY_FILE", "HYBRIDPF_TLS_CERT",
                    "HYBRIDPF_TLS_KEY"):
            full_env.pop(var, None)
        full_env.update(env or {})
        self._log = open(self.log_path, "wb")
        self.proc = subprocess.Popen(
            [str(binary), "serve", "--http", "127.0.0.1:0", "--grpc", "127.0.0.1:0",
             "--jobs-dir", str(workdir / "jobs"), *args],
            stdout=subprocess.PIPE,
            stderr=self._log,
            stdin=subprocess.DEVNULL,
            env=full_env,
        )
        line = self._first_line()
        words = dict(w.split("=", 1) for w in line.split() if "=" in w)
        if "http" not in words or "grpc" not in words:
            self.stop()
            raise RuntimeError(f"unexpected first line from hybridpf serve: {line!r}{self.log()}")
        tls = "--tls-cert" in args
        self.url = f"{'https' if tls else 'http'}://{words['http']}"
        self.grpc = words["grpc"]

    def _first_line(self) -> str:
        lines: "queue.Queue[bytes]" = queue.Queue()
        threading.Thread(
            target=lambda: lines.put(self.proc.stdout.readline()), daemon=True
        ).start()
        try:
            line = lines.get(timeout=STARTUP_S)
        except queue.Empty:
            self.stop()
            raise RuntimeError(f"hybridpf serve printed nothing in {STARTUP_S} s{self.log()}")
        if not line:
            self.stop()
            raise RuntimeError(f"hybridpf serve exited at start{self.log()}")
        return line.decode("utf-8", "replace").strip()

    def wait_ready(self, ssl_context=None) -> None:
        deadline = time.monotonic() + STARTUP_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"hybridpf serve exited ({self.proc.returncode}){self.log()}")
            try:
                with urllib.request.urlopen(self.url + "/readyz", timeout=5,
                                            context=ssl_context) as r:
                    if r.status == 200:
                        return
            except (urllib.error.URLError, OSError):
                pass
            time.sleep(0.05)
        raise RuntimeError(f"hybridpf serve was not ready in {STARTUP_S} s{self.log()}")

    def metric(self, name: str, api_key: Optional[str] = None) -> float:
        """One gauge or counter of /metrics (the sum over its labels)."""
        req = urllib.request.Request(self.url + "/metrics")
        if api_key:
            req.add_header("Authorization", f"Bearer {api_key}")
        with urllib.request.urlopen(req, timeout=10) as r:
            text = r.read().decode()
        values = [float(l.rsplit(" ", 1)[1]) for l in text.splitlines()
                  if l.startswith(name + " ") or l.startswith(name + "{")]
        return sum(values)

    def log(self) -> str:
        try:
            text = self.log_path.read_text(errors="replace")[-4000:]
        except OSError:
            return ""
        return f"\n--- server log ({self.log_path}) ---\n{text}" if text else ""

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stdout:
            self.proc.stdout.close()
        self._log.close()


@pytest.fixture(scope="session")
def binary() -> pathlib.Path:
    """The hybridpf binary (the tests that need it are skipped without it)."""
    path = hybridpf_bin()
    if path is None:
        pytest.skip("no hybridpf binary: build it (cargo build --release) or set HYBRIDPF_BIN")
    return path


@pytest.fixture(scope="session")
def start_server(binary, tmp_path_factory):
    """A factory: ``start_server(*flags, env=None, ready=True)`` starts a
    ``hybridpf serve`` with extra flags on ephemeral ports and returns its
    :class:`Server`; every server started is stopped at the end of the session."""
    servers: List[Server] = []

    def start(*flags: str, env: Optional[Dict[str, str]] = None, ssl_context=None,
              ready: bool = True) -> Server:
        server = Server(binary, list(flags), tmp_path_factory.mktemp("server"), env)
        servers.append(server)
        if ready:
            server.wait_ready(ssl_context)
        return server

    yield start
    for s in servers:
        s.stop()


@pytest.fixture(scope="session")
def server(start_server) -> Server:
    """A server with the defaults (those of ``hybridpf filter`` too)."""
    return start_server()


def sphere(n: int, noise: float = 0.01, seed: int = 0, dtype=np.float32) -> np.ndarray:
    """``n`` points on the unit sphere, moved along the normal by Gaussian
    noise of ``noise`` (a fraction of the radius)."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return (v * (1.0 + noise * rng.normal(size=(n, 1)))).astype(dtype)


@pytest.fixture(scope="session")
def make_cloud():
    """The :func:`sphere` factory."""
    return sphere


@pytest.fixture(scope="session")
def cloud() -> np.ndarray:
    """2,000 points on a unit sphere with 1 % noise, float32."""
    return sphere(2000)
