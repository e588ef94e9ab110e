"""Point-cloud denoising with the HybridPF network.

numpy in, numpy out, the trained weights inside: no PyTorch, no CUDA, no
server. Every function runs the same code as the ``hybridpf`` command line
(``denoise`` is ``hybridpf filter`` on an array, ``filter_file`` is
``hybridpf filter``, ``render`` is ``hybridpf render``), so a Python call
gives the CLI's result. Options are the CLI's flags with underscores
(``patch_size`` for ``--patch-size``); an option left out takes the CLI's
default. Unlike the CLI, no ``HYBRIDPF_*`` environment variable is read.

>>> import numpy as np, hybridpf
>>> noisy = np.random.default_rng(0).normal(size=(5000, 3)).astype(np.float32)
>>> clean = hybridpf.denoise(noisy)            # same shape and dtype

``hybridpf.Client`` talks to a running ``hybridpf serve`` instead.
"""

from __future__ import annotations

import json
import logging
import os
from typing import Any, Callable, Optional, Sequence, Union

import numpy as np

from . import _native
from ._native import __version__
from .client import Client, ServiceError

__all__ = [
    "Client",
    "Cloud",
    "Image",
    "ServiceError",
    "denoise",
    "estimate_noise",
    "filter_file",
    "model_info",
    "read",
    "render",
    "write",
    "__version__",
]

_log = logging.getLogger("hybridpf")

PathLike = Union[str, "os.PathLike[str]"]
Progress = Callable[[int, int], Any]


def _flags(options: dict) -> list:
    """Keyword options as the CLI's flags (``patch_size=500`` → ``--patch-size=500``)."""
    argv = []
    for name, value in options.items():
        if value is None:
            continue
        if isinstance(value, bool):
            raise TypeError(f"{name} takes a value, not {value!r}")
        if isinstance(value, (list, tuple)):
            value = ",".join(str(v) for v in value)
        elif isinstance(value, os.PathLike):
            value = os.fspath(value)
        argv.append(f"--{name.replace('_', '-')}={value}")
    return argv


def _points(points, name: str = "points") -> np.ndarray:
    """``points`` as an (N, 3) float32 or float64 array (no copy when it is one)."""
    array = np.asarray(points)
    if array.ndim != 2 or array.shape[1] != 3:
        raise ValueError(f"{name} must be an (N, 3) array, got shape {array.shape}")
    if array.dtype.kind != "f" or array.dtype.itemsize not in (4, 8):
        raise TypeError(f"{name} must be float32 or float64, got {array.dtype}")
    return array


def _to_native(array: np.ndarray) -> bytes:
    """An (N, 3) float array as the extension takes it: little-endian
    float64, row-major (float32 widens exactly, as the CLI reads it)."""
    return np.ascontiguousarray(array, dtype="<f8").tobytes()


def _from_native(data: bytes, dtype) -> np.ndarray:
    """The extension's little-endian float64 rows as an (N, 3) array of
    ``dtype`` (float32 rounds to nearest, as the CLI writes it)."""
    rows = np.frombuffer(data, dtype="<f8").reshape(-1, 3)
    return rows.astype(np.dtype(dtype).newbyteorder("="), copy=True)


def _progress(progress: Optional[Progress]):
    if progress is None:
        return None
    if not callable(progress):
        raise TypeError("progress must be a callable progress(done, total)")
    return lambda done, total, _unit: progress(done, total)


def denoise(
    points,
    *,
    alpha: Union[str, float] = "auto",
    iterations: Optional[int] = None,
    outliers: str = "keep",
    progress: Optional[Progress] = None,
    model: Optional[PathLike] = None,
    backend: Optional[str] = None,
    patch_size: Optional[int] = None,
    coverage: Optional[float] = None,
    tile_points: Optional[int] = None,
    tile_halo: Optional[float] = None,
    batch: Optional[int] = None,
    outlier_k: Optional[int] = None,
    outlier_multiplier: Optional[float] = None,
) -> np.ndarray:
    """Denoise an (N, 3) point cloud: ``hybridpf filter`` on an array.

    points: an (N, 3) float32 or float64 array, any memory order.
    Returns an array of the same shape and dtype, rows in the same order.
    Rows with a NaN or infinite coordinate are returned as they were.

    alpha: ``"auto"`` (the step size per patch from its estimated noise,
        with the model's schedule) or a positive number.
    iterations: denoising steps per patch (default: the model's schedule);
        0 returns the points unchanged.
    outliers: ``"keep"`` (no test) or ``"remove"`` (a statistical test run
        before denoising; the result has only the inliers, fewer rows).
    progress: ``progress(done, total)``, called after each network batch
        (patches, or points of finished tiles for large clouds).
    model: a ``.bpk`` model record (its ``.json`` beside it) instead of the
        embedded default. backend: ``"cpu"`` (default) or ``"wgpu"`` where
        built with it. patch_size, coverage, tile_points, tile_halo, batch,
        outlier_k, outlier_multiplier: as the CLI's flags (``hybridpf
        filter --help``).

    The GIL is released while the network runs; Ctrl-C stops it
    (KeyboardInterrupt) before its next batch. Raises ValueError for a bad
    shape or option, TypeError for a dtype other than float32/float64.
    Messages the CLI would print (the estimated noise, outliers found) go
    to the ``hybridpf`` logger at INFO.
    """
    array = _points(points)
    options = dict(
        alpha=alpha,
        iterations=iterations,
        outliers=outliers,
        model=model,
        backend=backend,
        patch_size=patch_size,
        coverage=coverage,
        tile_points=tile_points,
        tile_halo=tile_halo,
        batch=batch,
        outlier_k=outlier_k,
        outlier_multiplier=outlier_multiplier,
    )
    moved = _native.denoise(_to_native(array), _flags(options), _progress(progress), _log.info)
    return _from_native(moved, array.dtype)


def filter_file(
    src: PathLike, dst: PathLike, *, progress: Optional[Progress] = None, **options
) -> None:
    """``hybridpf filter SRC DST``: the output in the input's format, every
    other property unchanged, order kept.

    Takes every option of ``hybridpf filter --help`` with underscores:
    ``alpha``, ``iterations``, ``outliers`` (``"keep"``, ``"classify"``,
    ``"remove"``), ``classes`` (a list of class codes), ``emit``
    (``"displacement"``), ``output_format``, ``format`` (PLY encoding),
    ``stream``, ``scratch_dir``, ``model``, ``backend``, ``patch_size``, ...
    An unknown option raises TypeError; a bad value ValueError; a missing
    file FileNotFoundError (an OSError); a file that does not decode
    ValueError. ``progress`` and Ctrl-C as for ``denoise``.
    """
    argv = [os.fspath(src), os.fspath(dst)] + _flags(options)
    _native.filter_file(argv, _progress(progress), _log.info)


class Cloud:
    """A point cloud read from a file (``hybridpf.read``).

    ``xyz``: an (N, 3) float64 array, one row per point, in the file's own
    coordinates (LAS scale and offset applied; PCD rows without a return
    are NaN). Edit it in place or assign an array of the same shape, then
    ``hybridpf.write``: every other byte of the file is written as read.

    ``fields``: every other per-point attribute, by name, as numpy arrays of
    the file's own types (LAS: laspy's dimension names, e.g.
    ``intensity``, ``classification``, ``gps_time``, ``red``). A snapshot:
    edits to it are not written. PLY list properties, PCD fields with
    several values per point and LAS extra bytes are not in it.

    ``format``: ``"ply"``, ``"las"``, ``"laz"`` or ``"pcd"``.
    """

    def __init__(self, file: "_native.CloudFile"):
        self._file = file
        self._xyz = _from_native(file.xyz(), np.float64)
        self.fields = {
            name: np.frombuffer(data, dtype=dtype).copy() for name, dtype, data in file.fields()
        }

    @property
    def xyz(self) -> np.ndarray:
        return self._xyz

    @xyz.setter
    def xyz(self, value) -> None:
        array = np.array(value, dtype=np.float64)
        if array.shape != self._xyz.shape:
            raise ValueError(f"xyz must keep the cloud's shape {self._xyz.shape}, got {array.shape}")
        self._xyz = array

    @property
    def format(self) -> str:
        return self._file.format

    def __len__(self) -> int:
        return len(self._file)

    def __repr__(self) -> str:
        return f"Cloud({len(self)} points, format={self.format!r}, fields={list(self.fields)})"


def read(path: PathLike, format: Optional[str] = None) -> Cloud:
    """Read a PLY (ascii or binary), LAS, LAZ or PCD file into a ``Cloud``.

    ``format`` ("ply", "las", "laz", "pcd") is needed only where the bytes
    do not show it. A missing file raises FileNotFoundError, a file that
    does not decode ValueError.
    """
    return Cloud(_native.read(os.fspath(path), format))


def write(
    path: PathLike,
    cloud: Union[Cloud, np.ndarray],
    format: Optional[str] = None,
    encoding: Optional[str] = None,
) -> None:
    """Write a ``Cloud`` (its ``xyz``, every other byte as read) or an (N, 3)
    float32/float64 array (as a PLY of its dtype) to ``path``.

    ``format``: default the path's extension, else the cloud's own; LAS and
    LAZ convert into each other, nothing else converts. ``encoding`` (PLY):
    ``"ascii"``, ``"binary_little_endian"`` or ``"binary_big_endian"``.
    LAS coordinates are re-quantised to the file's scale and offset.
    """
    if isinstance(cloud, Cloud):
        cloud._file.write(os.fspath(path), _to_native(cloud.xyz), format, encoding)
        return
    array = _points(cloud, "cloud")
    dtype = "f4" if array.dtype.itemsize == 4 else "f8"
    _native.write_xyz(os.fspath(path), _to_native(array), dtype, format, encoding)


def estimate_noise(
    points, *, per_patch: bool = False, patch_size: int = 1000, estimator: Optional[str] = None
):
    """The estimated noise of a cloud: the per-axis standard deviation as a
    fraction of its bounding-sphere radius (what ``alpha="auto"`` reads).

    ``estimator``: ``None`` (as the filter reads it: the embedded learned
    noise head where it can read the cloud's patches, of 1000 points, and
    the classical residual estimate where not; a cloud's level is then the
    median of its patches'), ``"learned"`` (the head, or ValueError where it
    cannot read the patches) or ``"residual"`` (the classical estimator,
    which reads fine geometry such as thin walls and blades as noise).

    With ``per_patch=True``: ``(seeds, levels)``, each patch's seed point
    (a (P, 3) float64 array) and its level, as the filter plans its patches.
    Raises ValueError for clouds too small to estimate.
    """
    result = _native.estimate_noise(
        _to_native(_points(points)), per_patch, patch_size, estimator
    )
    if not per_patch:
        return result
    seeds, levels = result
    return _from_native(seeds, np.float64), np.frombuffer(levels, dtype="<f8").astype(np.float64)


def model_info() -> dict:
    """The embedded model's description (architecture, provenance, schedule)."""
    return json.loads(_native.model_info())


class Image:
    """A PNG picture; shows itself in Jupyter."""

    def __init__(self, png: bytes):
        self.png = png

    def _repr_png_(self) -> bytes:
        return self.png

    def save(self, path: PathLike) -> None:
        with open(path, "wb") as f:
            f.write(self.png)

    def __repr__(self) -> str:
        return f"Image({len(self.png)} bytes of PNG)"


def _positions(cloud, name: str) -> np.ndarray:
    if isinstance(cloud, Cloud):
        return cloud.xyz
    if isinstance(cloud, (str, os.PathLike)):
        return read(cloud).xyz
    return _points(cloud, name)


def render(
    before,
    after=None,
    *,
    path: Optional[PathLike] = None,
    azimuth: Optional[float] = None,
    elevation: Optional[float] = None,
    size: Optional[Union[str, Sequence[int]]] = None,
    point_size: Optional[int] = None,
    colormap: Optional[str] = None,
    max_displacement: Optional[float] = None,
) -> Image:
    """``hybridpf render``: a picture of ``before``, or of ``before`` and
    ``after`` side by side coloured by how far each point moved (the same
    points in the same order, as ``denoise`` returns them).

    ``before``/``after``: arrays, ``Cloud``s or paths. ``size``:
    ``"800x800"`` or ``(width, height)`` of one panel. Returns an ``Image``
    (shown inline in Jupyter); with ``path``, also writes the PNG there.
    """
    if size is not None and not isinstance(size, str):
        width, height = size
        size = f"{int(width)}x{int(height)}"
    argv = _flags(
        dict(
            azimuth=azimuth,
            elevation=elevation,
            size=size,
            point_size=point_size,
            colormap=colormap,
            max_displacement=max_displacement,
        )
    )
    first = _to_native(_positions(before, "before"))
    second = None if after is None else _to_native(_positions(after, "after"))
    image = Image(_native.render(first, second, argv))
    if path is not None:
        image.save(path)
    return image
