"""A client for the ``hybridpf serve`` service (HTTP, and gRPC when installed).

Only the standard library and numpy are needed; the gRPC transport is used
when a ``grpc_target`` is given and ``grpcio`` and ``protobuf`` import::

    from hybridpf import Client
    client = Client("http://127.0.0.1:8080")
    smooth = client.denoise(points)             # (N, 3) float32/float64 in and out
    client.filter_file("scan.laz", "out.laz", classes=[2, 6])
    job = client.submit(big_points)             # POST /v1/jobs
    smooth = client.result(job)                 # waits until the job is done

Every call is bounded by ``timeout`` seconds in total, waits included. Load
refusals (HTTP 429 and 503, gRPC ``RESOURCE_EXHAUSTED`` and ``UNAVAILABLE``)
and refused or reset connections are retried up to ``retries`` times,
honouring the server's ``Retry-After``; any other error answer raises
:class:`ServiceError`.
"""

from __future__ import annotations

import http.client
import json
import logging
import os
import random
import re
import socket
import ssl
import threading
import time
import urllib.parse
from typing import Any, Callable, Dict, Mapping, Optional, Tuple, Union

import numpy as np

__all__ = ["Client", "ServiceError"]

logger = logging.getLogger("hybridpf.client")

PathLike = Union[str, "os.PathLike[str]"]

#: The query parameters of ``POST /filter`` and ``POST /v1/jobs`` (docs/api.md).
OPTIONS = (
    "alpha",
    "iterations",
    "outliers",
    "outlier_k",
    "outlier_multiplier",
    "outlier_class",
    "classes",
    "emit",
)

#: gRPC status code name -> (the HTTP status of the same error, error_type),
#: from the error table of docs/api.md.
_GRPC_CODES = {
    "INVALID_ARGUMENT": (400, "malformed_input"),
    "UNAUTHENTICATED": (401, "unauthenticated"),
    "NOT_FOUND": (404, "not_found"),
    "FAILED_PRECONDITION": (409, "conflict"),
    "OUT_OF_RANGE": (413, "too_large"),
    "RESOURCE_EXHAUSTED": (429, "queue_full"),
    "INTERNAL": (500, "internal"),
    "UNAVAILABLE": (503, "unavailable"),
    "DEADLINE_EXCEEDED": (504, "deadline_exceeded"),
}

_RETRY_STATUSES = (429, 503)

_PLY_TYPES = {
    np.dtype(np.float32): ("float", "float32"),
    np.dtype(np.float64): ("double", "float64"),
}


class ServiceError(RuntimeError):
    """An error answer from the service (or an answer the client cannot read).

    Attributes:
        status: the HTTP status (for gRPC errors, the HTTP status of the same
            error in docs/api.md's table), or ``None``.
        error_type: the service's ``error_type`` (``malformed_input``,
            ``unauthenticated``, ``not_found``, ``conflict``, ``too_large``,
            ``unsupported_format``, ``queue_full``, ``internal``,
            ``unavailable``, ``deadline_exceeded``), ``invalid_response``
            when the answer could not be read, ``job_failed`` /
            ``job_cancelled`` from :meth:`Client.result`, or ``None``.
        message: the service's message, in its own words.
        code: the gRPC status code name (``"RESOURCE_EXHAUSTED"``), for gRPC
            errors only; else ``None``.
        retry_after: the ``Retry-After`` the answer carried, seconds, or ``None``.
    """

    def __init__(
        self,
        message: str,
        *,
        status: Optional[int] = None,
        error_type: Optional[str] = None,
        code: Optional[str] = None,
        retry_after: Optional[float] = None,
    ) -> None:
        self.status = status
        self.error_type = error_type
        self.message = message
        self.code = code
        self.retry_after = retry_after
        where = []
        if status is not None:
            where.append(str(status))
        if code is not None:
            where.append(code)
        if error_type is not None:
            where.append(error_type)
        super().__init__(f"{' '.join(where)}: {message}" if where else message)


class _Retry(Exception):
    """Internal: the attempt may be retried (after ``wait`` seconds if given)."""

    def __init__(self, error: BaseException, wait: Optional[float], why: str) -> None:
        super().__init__(why)
        self.error = error
        self.wait = wait
        self.why = why


class _Response:
    def __init__(
        self, status: int, reason: str, headers: http.client.HTTPMessage, body: bytes
    ) -> None:
        self.status = status
        self.reason = reason
        self.headers = headers
        self.body = body


# --------------------------------------------------------------------------
# PLY
# --------------------------------------------------------------------------


def _check_points(points: Any) -> np.ndarray:
    arr = np.asarray(points)
    if arr.dtype.kind != "f" or arr.dtype.itemsize not in (4, 8):
        raise TypeError(
            f"points must be float32 or float64, not {arr.dtype} "
            "(convert with points.astype(numpy.float32))"
        )
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), not {arr.shape}")
    return arr


def _native(dtype: np.dtype) -> np.dtype:
    return np.dtype(np.float32) if dtype.itemsize == 4 else np.dtype(np.float64)


def _encode_ply(points: np.ndarray) -> bytes:
    """A binary little-endian PLY of x, y, z in the array's precision."""
    dtype = _native(points.dtype)
    name = _PLY_TYPES[dtype][0]
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment hybridpf python client\n"
        f"element vertex {points.shape[0]}\n"
        f"property {name} x\nproperty {name} y\nproperty {name} z\nend_header\n"
    ).encode("ascii")
    data = np.ascontiguousarray(points, dtype=dtype.newbyteorder("<"))
    return header + data.tobytes()


def _decode_ply(body: bytes, dtype: np.dtype, *, status: int = 200) -> np.ndarray:
    """The (N, 3) positions of a binary little-endian PLY holding exactly one
    vertex element with exactly x, y, z of ``dtype``; ServiceError otherwise."""

    def bad(why: str) -> ServiceError:
        return ServiceError(
            f"the service's answer is not the PLY expected: {why}",
            status=status,
            error_type="invalid_response",
        )

    match = re.search(rb"end_header\r?\n", body[:1 << 16])
    if not body.startswith(b"ply") or match is None:
        raise bad("no PLY header")
    try:
        lines = body[: match.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise bad("the header is not ASCII") from None
    if not lines or lines[0].strip() != "ply":
        raise bad("no 'ply' magic")
    fmt = None
    elements = []  # (name, count, [(type, name)])
    for line in lines[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1:]
        elif words[0] == "element" and len(words) == 3:
            try:
                count = int(words[2])
            except ValueError:
                raise bad(f"element count {words[2]!r}") from None
            elements.append((words[1], count, []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(tuple(words[1:]))
        else:
            raise bad(f"header line {line!r}")
    if fmt != ["binary_little_endian", "1.0"]:
        raise bad(f"format {' '.join(fmt or [])!r}, not binary_little_endian 1.0")
    if len(elements) != 1 or elements[0][0] != "vertex":
        raise bad(f"elements {[e[0] for e in elements]}, not one 'vertex' element")
    _, count, props = elements[0]
    types = _PLY_TYPES[dtype]
    names = [p[-1] for p in props]
    if names != ["x", "y", "z"] or any(len(p) != 2 or p[0] not in types for p in props):
        raise bad(
            f"vertex properties {[' '.join(p) for p in props]}, "
            f"not exactly x, y, z of type {types[0]}"
        )
    data = body[match.end():]
    want = count * 3 * dtype.itemsize
    if count < 0 or len(data) != want:
        raise bad(f"{len(data)} bytes of data for {count} vertices ({want} expected)")
    return np.frombuffer(data, dtype=dtype.newbyteorder("<")).reshape(count, 3).astype(dtype)


# --------------------------------------------------------------------------
# options
# --------------------------------------------------------------------------


def _check_options(options: Mapping[str, Any]) -> Dict[str, Any]:
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise TypeError(
            f"unknown option(s) {', '.join(unknown)}; the service takes {', '.join(OPTIONS)}"
        )
    out = {}
    for key in OPTIONS:
        value = options.get(key)
        if value is None or value is False:
            continue
        if key == "emit" and value is True:
            value = "displacement"
        out[key] = value
    return out


def _format_value(key: str, value: Any) -> str:
    if isinstance(value, (list, tuple, np.ndarray)):
        return ",".join(_format_value(key, v) for v in value)
    if isinstance(value, bool):
        raise TypeError(f"option {key}={value!r}: not a boolean option")
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


def _query(options: Mapping[str, Any]) -> str:
    # The service reads the query as it is, without percent-decoding, so
    # commas (classes=2,6), '+' and '.' go as they are.
    return "&".join(
        f"{key}={urllib.parse.quote(_format_value(key, value), safe=',.+-_')}"
        for key, value in _check_options(options).items()
    )


def _denoise_options(options: Mapping[str, Any]) -> Dict[str, Any]:
    opts = _check_options(options)
    if "emit" in opts:
        raise ValueError(
            "emit= adds a per-point property that an (N, 3) array cannot hold: "
            "use filter_file() for it"
        )
    if str(opts.get("outliers", "keep")) == "classify":
        raise ValueError(
            "outliers='classify' adds a classification property that an (N, 3) array "
            "cannot hold: use outliers='remove', or filter_file()"
        )
    return opts


def _header_number(value: Optional[str]) -> Union[int, float, str, None]:
    if value is None:
        return None
    try:
        return int(value)
    except ValueError:
        pass
    try:
        return float(value)
    except ValueError:
        return value


def _retry_after(value: Optional[str]) -> Optional[float]:
    if value is None:
        return None
    try:
        return max(0.0, float(value))
    except ValueError:
        pass
    try:  # an HTTP date
        from email.utils import parsedate_to_datetime

        return max(0.0, parsedate_to_datetime(value).timestamp() - time.time())
    except (TypeError, ValueError, IndexError):
        return None


# --------------------------------------------------------------------------
# the client
# --------------------------------------------------------------------------


class Client:
    """A client of one ``hybridpf serve`` (HTTP, optionally gRPC).

    Args:
        url: the HTTP base URL (``http://`` or ``https://``; a path prefix is
            kept, for a service behind a proxy).
        api_key: sent as ``Authorization: Bearer KEY`` on every HTTP request
            and as ``authorization`` metadata on every gRPC call; defaults to
            the environment's ``HYBRIDPF_API_KEY``.
        timeout: seconds each call may take in total, retries and waits
            included (``TimeoutError`` after it).
        retries: how many times one call is retried after a load refusal
            (429, 503, ``RESOURCE_EXHAUSTED``, ``UNAVAILABLE``) or a refused or
            reset connection.
        backoff: the first wait, seconds, where the server gave no
            ``Retry-After``; doubled at each retry, jittered.
        grpc_target: ``host:port`` of the gRPC listener; when given,
            :meth:`denoise` uses the ``Filter`` RPC (needs ``pip install
            grpcio protobuf``).
        tls_cert: a PEM file of the certificate(s) to trust, for ``https://``
            and for a TLS gRPC channel (without it gRPC is plain text unless
            ``url`` is ``https://``, which then trusts the system's roots).

    Attributes:
        retries_made: retries made so far by this client, all calls together.

    The client is safe to share between threads (each HTTP request has its own
    connection; the gRPC channel is shared).
    """

    def __init__(
        self,
        url: str = "http://127.0.0.1:8080",
        *,
        api_key: Optional[str] = None,
        timeout: float = 300.0,
        retries: int = 5,
        backoff: float = 0.5,
        grpc_target: Optional[str] = None,
        tls_cert: Optional[PathLike] = None,
    ) -> None:
        parsed = urllib.parse.urlsplit(url)
        if parsed.scheme not in ("http", "https") or not parsed.hostname:
            raise ValueError(f"url must be http://HOST[:PORT] or https://..., not {url!r}")
        if timeout <= 0:
            raise ValueError("timeout must be positive")
        if retries < 0:
            raise ValueError("retries must be at least 0")
        self.url = url.rstrip("/")
        self._scheme = parsed.scheme
        self._host = parsed.hostname
        self._port = parsed.port
        self._prefix = parsed.path.rstrip("/")
        if api_key is None:
            api_key = os.environ.get("HYBRIDPF_API_KEY") or None
        self.api_key = api_key
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.backoff = float(backoff)
        self.grpc_target = grpc_target
        self.tls_cert = os.fspath(tls_cert) if tls_cert is not None else None
        self.retries_made = 0
        self._lock = threading.Lock()
        self._job_dtypes: Dict[str, np.dtype] = {}
        self._ssl: Optional[ssl.SSLContext] = None
        if self._scheme == "https":
            self._ssl = ssl.create_default_context(cafile=self.tls_cert)
        self._grpc = None  # (grpc module, pb2 module, stub, channel)
        if grpc_target is not None:
            self._grpc = self._open_grpc(grpc_target)

    def __repr__(self) -> str:
        grpc = f", grpc_target={self.grpc_target!r}" if self.grpc_target else ""
        return f"Client({self.url!r}{grpc})"

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def close(self) -> None:
        """Closes the gRPC channel, if one is open (HTTP holds no connection);
        a later gRPC call opens a new one."""
        with self._lock:
            grpc, self._grpc = self._grpc, None
        if grpc is not None:
            grpc[3].close()

    # ---------------------------------------------------------------- public

    def denoise(self, points: Any, **options: Any) -> np.ndarray:
        """Denoises a point cloud and returns the filtered points.

        Args:
            points: an (N, 3) array of float32 or float64, any memory order.
            **options: the service's options (docs/api.md): ``alpha`` (``"auto"``
                or a positive number), ``iterations`` (0-32), ``outliers``
                (``"keep"`` or ``"remove"``), ``outlier_k``,
                ``outlier_multiplier``, ``outlier_class``, ``classes`` (a
                list or ``"2,6"``; HTTP only, and the array has no classes).
                ``emit`` and ``outliers="classify"`` add a property that an
                array cannot hold: use :meth:`filter_file`.

        Over HTTP the points go to ``POST /filter`` as a binary little-endian
        PLY of x, y, z in the array's precision; with ``grpc_target`` they go
        to the ``Filter`` RPC packed as the proto's ``Cloud.positions``.

        Returns:
            an (M, 3) array of the input's dtype, in the input's order; M is N
            but with ``outliers="remove"``, where the flagged points are left out.

        Raises:
            TypeError: points not float32/float64, or an unknown option.
            ValueError: points not of shape (N, 3), or an option an array
                cannot carry.
            ServiceError: the service refused the cloud or the options.
            TimeoutError: ``timeout`` passed.
        """
        arr = _check_points(points)
        opts = _denoise_options(options)
        dtype = _native(arr.dtype)
        if self.grpc_target is not None:
            return self._grpc_denoise(arr, dtype, opts)
        body = _encode_ply(arr)
        resp = self._call(
            "POST", "/filter", body=body, query=_query(opts), content_type="application/ply"
        )
        return _decode_ply(resp.body, dtype, status=resp.status)

    def filter_file(self, src: PathLike, dst: PathLike, **options: Any) -> Dict[str, Any]:
        """Filters a PLY, LAS, LAZ or PCD file through ``POST /filter``.

        The file's bytes are sent as they are (``application/octet-stream``:
        the service tells the format by the bytes) and the answer, the same
        format with every other attribute unchanged, is written to ``dst``
        (through a temporary file beside it and a rename, so ``dst`` is never
        half written). Always over HTTP: the gRPC messages carry positions,
        not files.

        Args:
            src: the input file.
            dst: where the filtered file goes (replaced if it exists).
            **options: the query of ``/filter`` (see :meth:`denoise`), here
                with ``emit="displacement"``, ``outliers="classify"`` and
                ``classes=[2, 6]`` too.

        Returns:
            the answer's headers that say something: ``point_count``,
            ``noise_level`` (with ``alpha="auto"``), ``queue_time``,
            ``inference_time``, ``total_time``, ``request_id``, and where
            present ``unmovable_points``, ``outliers``, ``removed_points``;
            ``content_type``.

        Raises:
            ServiceError, TimeoutError, TypeError: as :meth:`denoise`.
        """
        with open(src, "rb") as f:
            body = f.read()
        resp = self._call(
            "POST",
            "/filter",
            body=body,
            query=_query(options),
            content_type="application/octet-stream",
        )
        _write_atomically(dst, resp.body)
        info: Dict[str, Any] = {}
        for header in (
            "x-point-count",
            "x-noise-level",
            "x-queue-time",
            "x-inference-time",
            "x-total-time",
            "x-unmovable-points",
            "x-outliers",
            "x-removed-points",
        ):
            value = resp.headers.get(header)
            if value is not None:
                info[header[2:].replace("-", "_")] = _header_number(value)
        if resp.headers.get("x-request-id") is not None:
            info["request_id"] = resp.headers["x-request-id"]
        info["content_type"] = resp.headers.get("content-type")
        return info

    def submit(self, points_or_path: Any, **options: Any) -> str:
        """Submits a long job (``POST /v1/jobs``) and returns its id at once.

        Args:
            points_or_path: an (N, 3) float32/float64 array (sent as a binary
                PLY; :meth:`result` then answers an array of its dtype) or
                the path of a PLY, LAS, LAZ or PCD file (sent as it is;
                :meth:`result` answers the file's bytes).
            **options: the query of ``/filter`` (see :meth:`filter_file`).

        Returns:
            the job's id (32 hex digits), the capability to read its result.

        Raises:
            ServiceError (413 over the spool's quota, 429 after the retries
            when the spool stays full, ...), TimeoutError, TypeError,
            ValueError.
        """
        if isinstance(points_or_path, (str, bytes, os.PathLike)):
            dtype = None
            with open(points_or_path, "rb") as f:
                body = f.read()
            content_type = "application/octet-stream"
        else:
            arr = _check_points(points_or_path)
            dtype = _native(arr.dtype)
            options = _denoise_options(options)
            body = _encode_ply(arr)
            content_type = "application/ply"
        # A job created twice costs a cloud's work: a connection reset after
        # the body was sent is not retried.
        resp = self._call(
            "POST",
            "/v1/jobs",
            body=body,
            query=_query(options),
            content_type=content_type,
            idempotent=False,
        )
        record = self._json(resp)
        job_id = record.get("id") if isinstance(record, dict) else None
        if not isinstance(job_id, str) or not job_id:
            raise ServiceError(
                f"the job answer has no id: {record!r}",
                status=resp.status,
                error_type="invalid_response",
            )
        if dtype is not None:
            with self._lock:
                self._job_dtypes[job_id] = dtype
        return job_id

    def status(self, job_id: str) -> Dict[str, Any]:
        """The job's record (``GET /v1/jobs/{id}``): ``state`` (``queued``,
        ``running``, ``done``, ``failed``, ``cancelled``), ``points_done`` of
        ``points_total``, ``tiles_done`` of ``tiles_total``, ``eta_s``,
        ``attempts``, ``error``, ``url``, ``result_url`` once done, ...

        Raises:
            ServiceError: 404 for an unknown id (or one created with another key).
        """
        return self._status(job_id, None)

    def _status(self, job_id: str, deadline: Optional[float]) -> Dict[str, Any]:
        return self._json(self._call("GET", f"/v1/jobs/{_job_path(job_id)}", deadline=deadline))

    def result(
        self, job_id: str, *, wait: bool = True, poll: float = 1.0
    ) -> Union[np.ndarray, bytes]:
        """The filtered cloud of a job (``GET /v1/jobs/{id}/result``).

        Args:
            job_id: the id :meth:`submit` returned.
            wait: poll the job's state every ``poll`` seconds until it is
                done (within ``timeout``); with ``wait=False`` a job not yet
                done raises ServiceError 409 (``conflict``).
            poll: seconds between polls.

        Returns:
            an (M, 3) array of the submitted dtype when this client submitted
            the job from an array, else the result file's bytes.

        Raises:
            ServiceError: the job failed (``error_type="job_failed"``, the
                job's ``error`` as message), was cancelled
                (``"job_cancelled"``), or is unknown (404).
            TimeoutError: the job was not done within ``timeout``.
        """
        deadline = time.monotonic() + self.timeout
        if wait:
            while True:
                record = self._status(job_id, deadline)
                state = record.get("state")
                if state == "done":
                    break
                if state == "failed":
                    raise ServiceError(
                        f"job {job_id} failed: {record.get('error')}", error_type="job_failed"
                    )
                if state == "cancelled":
                    raise ServiceError(
                        f"job {job_id} was cancelled", error_type="job_cancelled"
                    )
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(
                        f"job {job_id} is still {state} after {self.timeout:g} s "
                        f"({record.get('points_done')} of {record.get('points_total')} points)"
                    )
                time.sleep(min(max(poll, 0.01), left))
        resp = self._call(
            "GET", f"/v1/jobs/{_job_path(job_id)}/result", deadline=deadline
        )
        with self._lock:
            dtype = self._job_dtypes.get(job_id)
        if dtype is None:
            return resp.body
        return _decode_ply(resp.body, dtype, status=resp.status)

    def delete(self, job_id: str) -> Dict[str, Any]:
        """Cancels a job and deletes its files (``DELETE /v1/jobs/{id}``); a
        running job stops after its current tile. Returns the job's record as
        the service answers it.

        Raises:
            ServiceError: 404 for an unknown id.
        """
        record = self._json(self._call("DELETE", f"/v1/jobs/{_job_path(job_id)}"))
        with self._lock:
            self._job_dtypes.pop(job_id, None)
        return record

    def info(self) -> Dict[str, Any]:
        """``GET /v1/info``: the model, backend, limits, patching, formats and
        jobs settings of the service."""
        return self._json(self._call("GET", "/v1/info"))

    def ready(self) -> bool:
        """Whether ``GET /readyz`` answers 200 (one try, no retries)."""
        try:
            resp = self._request("GET", "/readyz", None, "", None, min(self.timeout, 10.0))
        except (OSError, http.client.HTTPException):
            return False
        return resp.status == 200

    # -------------------------------------------------------------- plumbing

    def _count_retry(self) -> int:
        with self._lock:
            self.retries_made += 1
            return self.retries_made

    def _with_retries(
        self, what: str, attempt_once: Callable[[float], Any], deadline: Optional[float]
    ) -> Any:
        """Runs ``attempt_once(seconds_left)`` until it returns, retrying on
        ``_Retry`` up to ``self.retries`` times and within the deadline."""
        if deadline is None:
            deadline = time.monotonic() + self.timeout
        attempt = 0
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"{what}: no answer within {self.timeout:g} s")
            try:
                return attempt_once(left)
            except _Retry as r:
                if attempt >= self.retries:
                    raise r.error from None
                if r.wait is not None:
                    wait = r.wait
                else:
                    wait = self.backoff * (2 ** attempt) * random.uniform(0.5, 1.5)
                left = deadline - time.monotonic()
                if wait >= left:
                    # Waiting would take the call past its timeout: the
                    # refusal is the answer.
                    logger.info(
                        "%s: %s; not retrying, the wait (%.2f s) is beyond the %.2f s left",
                        what, r.why, wait, max(left, 0.0),
                    )
                    raise r.error from None
                attempt += 1
                total = self._count_retry()
                logger.info(
                    "%s: %s; retry %d of %d in %.2f s (%d retries by this client)",
                    what, r.why, attempt, self.retries, wait, total,
                )
                time.sleep(wait)

    def _headers(self, content_type: Optional[str]) -> Dict[str, str]:
        headers = {"Accept": "*/*", "User-Agent": "hybridpf-python-client"}
        if content_type is not None:
            headers["Content-Type"] = content_type
        if self.api_key:
            headers["Authorization"] = f"Bearer {self.api_key}"
        return headers

    def _request(
        self,
        method: str,
        path: str,
        body: Optional[bytes],
        query: str,
        content_type: Optional[str],
        timeout: float,
    ) -> _Response:
        if self._scheme == "https":
            conn: http.client.HTTPConnection = http.client.HTTPSConnection(
                self._host, self._port, timeout=timeout, context=self._ssl
            )
        else:
            conn = http.client.HTTPConnection(self._host, self._port, timeout=timeout)
        target = self._prefix + path + (f"?{query}" if query else "")
        try:
            conn.request(method, target, body=body, headers=self._headers(content_type))
            r = conn.getresponse()
            data = r.read()
            return _Response(r.status, r.reason, r.headers, data)
        finally:
            conn.close()

    def _call(
        self,
        method: str,
        path: str,
        *,
        body: Optional[bytes] = None,
        query: str = "",
        content_type: Optional[str] = None,
        idempotent: bool = True,
        deadline: Optional[float] = None,
    ) -> _Response:
        what = f"{method} {path}"

        def once(left: float) -> _Response:
            try:
                resp = self._request(method, path, body, query, content_type, left)
            except ConnectionRefusedError as e:
                raise _Retry(e, None, "connection refused") from e
            except (ConnectionResetError, BrokenPipeError, http.client.RemoteDisconnected,
                    http.client.IncompleteRead) as e:
                if idempotent:
                    raise _Retry(e, None, f"connection lost ({e.__class__.__name__})") from e
                raise
            except (socket.timeout, TimeoutError) as e:
                raise TimeoutError(f"{what}: no answer within {self.timeout:g} s") from e
            if 200 <= resp.status < 300:
                return resp
            error = self._http_error(resp)
            if resp.status in _RETRY_STATUSES:
                raise _Retry(error, error.retry_after, f"{resp.status} {error.error_type}")
            raise error

        return self._with_retries(what, once, deadline)

    def _http_error(self, resp: _Response) -> ServiceError:
        message = None
        error_type = None
        try:
            doc = json.loads(resp.body.decode("utf-8"))
            if isinstance(doc, dict):
                message = doc.get("error")
                error_type = doc.get("error_type")
        except (UnicodeDecodeError, ValueError):
            pass
        if message is None:
            text = resp.body.decode("utf-8", "replace").strip()
            message = text[:500] or resp.reason or f"HTTP {resp.status}"
        if resp.status == 401:
            if self.api_key:
                message = (
                    f"the service refused the API key ({message}); check api_key= "
                    "or HYBRIDPF_API_KEY"
                )
            else:
                message = (
                    f"the service requires an API key ({message}): pass api_key= "
                    "or set HYBRIDPF_API_KEY"
                )
        return ServiceError(
            message,
            status=resp.status,
            error_type=error_type,
            retry_after=_retry_after(resp.headers.get("retry-after")),
        )

    @staticmethod
    def _json(resp: _Response) -> Any:
        try:
            return json.loads(resp.body.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            raise ServiceError(
                f"the answer is not JSON: {resp.body[:200]!r}",
                status=resp.status,
                error_type="invalid_response",
            ) from None

    # ------------------------------------------------------------------ gRPC

    def _open_grpc(self, target: str) -> Tuple[Any, Any, Any, Any]:
        try:
            import grpc  # noqa: F401
            import google.protobuf  # noqa: F401
        except ImportError as e:
            raise ImportError(
                f"grpc_target={target!r} needs the gRPC packages: pip install grpcio protobuf"
            ) from e
        try:
            from ._proto import denoise_pb2, denoise_pb2_grpc
        except Exception as e:  # a protobuf/grpcio older than the generated code
            raise ImportError(
                f"hybridpf's gRPC stubs do not load with the installed packages ({e}): "
                "pip install -U grpcio protobuf"
            ) from e
        limits = [("grpc.max_send_message_length", -1), ("grpc.max_receive_message_length", -1)]
        if self.tls_cert is not None or self._scheme == "https":
            roots = None
            if self.tls_cert is not None:
                with open(self.tls_cert, "rb") as f:
                    roots = f.read()
            creds = grpc.ssl_channel_credentials(root_certificates=roots)
            channel = grpc.secure_channel(target, creds, options=limits)
        else:
            channel = grpc.insecure_channel(target, options=limits)
        return grpc, denoise_pb2, denoise_pb2_grpc.DenoiserStub(channel), channel

    def _grpc_options(self, pb2: Any, opts: Mapping[str, Any]) -> Any:
        if "classes" in opts:
            raise ValueError("classes= has no gRPC equivalent (HTTP and CLI only)")
        o = pb2.FilterOptions()
        alpha = opts.get("alpha")
        if alpha is not None and str(alpha) != "auto":
            try:
                o.alpha = float(alpha)
            except ValueError:
                raise ValueError(f"alpha {alpha!r} is neither 'auto' nor a number") from None
            if not o.alpha > 0:
                # 0 means auto over gRPC; refuse it as HTTP does.
                raise ValueError("alpha must be a positive number or 'auto'")
        for key in ("iterations", "outlier_k", "outlier_class"):
            if key in opts:
                setattr(o, key, int(opts[key]))
        if "outlier_multiplier" in opts:
            o.outlier_multiplier = float(opts["outlier_multiplier"])
        if "outliers" in opts:
            name = f"OUTLIER_ACTION_{str(opts['outliers']).upper()}"
            if name not in pb2.OutlierAction.keys():
                raise ValueError(f"outliers {opts['outliers']!r} is not keep, classify or remove")
            o.outliers = pb2.OutlierAction.Value(name)
        if opts.get("emit") is not None:
            if str(opts["emit"]) != "displacement":
                raise ValueError(f"emit {opts['emit']!r} is not 'displacement'")
            o.emit_displacement = True
        return o

    def _grpc_denoise(self, arr: np.ndarray, dtype: np.dtype, opts: Mapping[str, Any]) -> np.ndarray:
        with self._lock:
            if self._grpc is None:
                self._grpc = self._open_grpc(self.grpc_target)
            grpc, pb2, stub, _ = self._grpc
        f64 = dtype.itemsize == 8
        request = pb2.FilterRequest(
            cloud=pb2.Cloud(
                num_points=arr.shape[0],
                positions=np.ascontiguousarray(arr, dtype=dtype.newbyteorder("<")).tobytes(),
                positions_f64=f64,
            ),
            options=self._grpc_options(pb2, opts),
        )
        metadata = [("authorization", f"Bearer {self.api_key}")] if self.api_key else None

        def once(left: float) -> Any:
            started = time.monotonic()
            try:
                return stub.Filter(request, timeout=left, metadata=metadata)
            except grpc.RpcError as e:
                if (
                    getattr(e, "code", None) is not None
                    and e.code() == grpc.StatusCode.DEADLINE_EXCEEDED
                    and time.monotonic() - started >= left * 0.99
                ):
                    # This client's own deadline, not the service's 504.
                    raise TimeoutError(f"gRPC Filter: no answer within {self.timeout:g} s") from None
                raise self._grpc_error(grpc, e) from None

        response = self._with_retries("gRPC Filter", once, None)
        cloud = response.cloud
        n = cloud.num_points
        want = n * 3 * (8 if cloud.positions_f64 else 4)
        if cloud.positions_f64 != f64 or len(cloud.positions) != want:
            raise ServiceError(
                f"the answer's cloud holds {len(cloud.positions)} bytes of "
                f"{'float64' if cloud.positions_f64 else 'float32'} positions for {n} points",
                error_type="invalid_response",
            )
        return np.frombuffer(cloud.positions, dtype=dtype.newbyteorder("<")).reshape(n, 3).astype(dtype)

    def _grpc_error(self, grpc: Any, e: Any) -> BaseException:
        code = e.code() if hasattr(e, "code") else None
        name = code.name if code is not None else "UNKNOWN"
        status, error_type = _GRPC_CODES.get(name, (None, None))
        message = (e.details() if hasattr(e, "details") else None) or str(e)
        if name == "UNAUTHENTICATED":
            message = (
                f"the service {'refused the' if self.api_key else 'requires an'} API key "
                f"({message}): check api_key= or HYBRIDPF_API_KEY"
            )
        retry_after = None
        for k, v in (e.trailing_metadata() or ()) if hasattr(e, "trailing_metadata") else ():
            if k == "retry-after":
                retry_after = _retry_after(v)
            elif k == "grpc-retry-pushback-ms" and retry_after is None:
                try:
                    retry_after = max(0.0, float(v) / 1000.0)
                except ValueError:
                    pass
        error = ServiceError(
            message, status=status, error_type=error_type, code=name, retry_after=retry_after
        )
        if name in ("RESOURCE_EXHAUSTED", "UNAVAILABLE"):
            return _Retry(error, retry_after, name)
        return error


def _job_path(job_id: str) -> str:
    if not isinstance(job_id, str) or not job_id:
        raise TypeError("job_id must be the id submit() returned")
    return urllib.parse.quote(job_id, safe="")


def _write_atomically(dst: PathLike, data: bytes) -> None:
    dst = os.fspath(dst)
    directory = os.path.dirname(os.path.abspath(dst))
    base = os.path.basename(dst)
    while True:
        tmp = os.path.join(directory, f".{base}.{os.getpid()}.{random.getrandbits(32):08x}.part")
        try:
            # Created as open() would create dst (0666 less the umask).
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
            break
        except FileExistsError:
            continue
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, dst)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
