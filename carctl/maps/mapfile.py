"""Race map files (``*.npz``, format in docs/race.md): save, load, refuse bad ones.

A map file is a numpy ``.npz`` archive (a zip of ``.npy`` arrays, read without pickle) whose
``format`` and ``version`` entries say what it is. The occupancy is stored sparse (only the
cells that were hit), so a 400 m track's map is a few hundred kB. Loading checks every
entry and raises :class:`MapFileError` (exit 2) with the file, the entry and the reason.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from carctl.errors import UsageError
from carctl.files import write_atomically
from carctl.messages import FloatArray
from carctl.pipeline.race.gridmap import GridSpec, Occupancy
from carctl.pipeline.race.raceline import Corridor
from carctl.pipeline.race.racemap import RaceMap

FORMAT = "carctl-race-map"
VERSION = 1
SUFFIX = ".npz"
MAX_CELLS = 50_000_000
"""Largest grid a file may declare (a 350 m × 350 m area at 5 cm)."""


class MapFileError(UsageError):
    """A map file is missing, unreadable or malformed."""


def encode(race_map: RaceMap) -> bytes:
    occ = race_map.occupancy
    flat = occ.cells
    hits = occ.hits.ravel()[flat]
    mean = occ.mean
    spec = occ.spec
    arrays: dict[str, Any] = {
        "format": np.array(FORMAT),
        "version": np.array(VERSION, dtype=np.int64),
        "meta": np.array(json.dumps(race_map.meta, sort_keys=True)),
        "grid": np.array(
            [spec.origin_x, spec.origin_y, spec.resolution, spec.width, spec.height],
            dtype=np.float64,
        ),
        "cells": flat.astype(np.int64),
        "cell_hits": hits.astype(np.uint16),
        "cell_mean": mean.astype(np.float64),
        "center": race_map.corridor.center,
        "width_left": race_map.corridor.width_left,
        "width_right": race_map.corridor.width_right,
        "path": race_map.path,
        "start": race_map.start,
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def save_map(race_map: RaceMap, path: Path) -> Path:
    """Write atomically (a crash mid-write never leaves half a map)."""
    write_atomically(path, encode(race_map), mode=0o644)
    return path


def _get(data: Any, source: str, key: str, dtype_kind: str, ndim: int) -> npt.NDArray[Any]:
    if key not in data.files:
        raise MapFileError(source, key, "missing")
    try:
        arr = data[key]
    except (ValueError, OSError, zipfile.BadZipFile) as exc:
        raise MapFileError(source, key, f"cannot read: {exc}") from None
    if arr.dtype.kind not in dtype_kind or arr.ndim != ndim:
        raise MapFileError(source, key, f"expected a {ndim}-d array of kind {dtype_kind!r}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise MapFileError(source, key, "contains non-finite values")
    out: npt.NDArray[Any] = arr
    return out


def _points(data: Any, source: str, key: str, n: int | None = None) -> FloatArray:
    arr = _get(data, source, key, "f", 2).astype(np.float64)
    if arr.shape[1] != 2 or (n is not None and len(arr) != n):
        raise MapFileError(source, key, "expected one [x, y] row per point")
    return arr


def _header(data: Any, source: str) -> None:
    fmt = _get(data, source, "format", "U", 0)
    if str(fmt) != FORMAT:
        raise MapFileError(source, "format", f"expected {FORMAT!r}, got {str(fmt)!r}")
    version = int(_get(data, source, "version", "iu", 0))
    if version != VERSION:
        raise MapFileError(source, "version", f"unsupported version {version} (known: {VERSION})")


def _occupancy(data: Any, source: str) -> Occupancy:
    grid = _get(data, source, "grid", "f", 1)
    if grid.shape != (5,) or grid[2] <= 0 or grid[3] < 1 or grid[4] < 1:
        raise MapFileError(source, "grid", "expected [origin_x, origin_y, resolution>0, w, h]")
    w, h = int(grid[3]), int(grid[4])
    if w * h > MAX_CELLS:
        raise MapFileError(source, "grid", f"{w} × {h} cells is larger than {MAX_CELLS}")
    spec = GridSpec(float(grid[0]), float(grid[1]), float(grid[2]), w, h)
    cells = _get(data, source, "cells", "iu", 1).astype(np.int64)
    hits = _get(data, source, "cell_hits", "u", 1)
    mean = _points(data, source, "cell_mean", len(cells))
    if len(hits) != len(cells):
        raise MapFileError(source, "cell_hits", "expected one count per cell")
    if len(cells) and (cells.min() < 0 or cells.max() >= w * h):
        raise MapFileError(source, "cells", "cell index outside the grid")
    order = np.argsort(cells, kind="stable")
    cells, hits, mean = cells[order], hits[order], mean[order]
    if len(cells) > 1 and (np.diff(cells) == 0).any():
        raise MapFileError(source, "cells", "a cell is listed twice")
    return Occupancy.from_cells(spec, cells, hits.astype(np.uint16), mean)


def _corridor(data: Any, source: str) -> Corridor:
    center = _points(data, source, "center")
    if len(center) < 8:
        raise MapFileError(source, "center", f"needs at least 8 points, got {len(center)}")
    widths = []
    for key in ("width_left", "width_right"):
        arr = _get(data, source, key, "f", 1).astype(np.float64)
        if arr.shape != (len(center),):
            raise MapFileError(source, key, "expected one width per centre point")
        if (arr < 0).any():
            raise MapFileError(source, key, "widths must not be negative")
        widths.append(arr)
    return Corridor(center, widths[0], widths[1])


def decode(raw: bytes, source: str) -> RaceMap:
    try:
        data = np.load(io.BytesIO(raw), allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError):
        raise MapFileError(source, "", "not a carctl race map (expected an .npz archive)") from None
    with data:
        _header(data, source)
        occupancy = _occupancy(data, source)
        corridor = _corridor(data, source)
        path = _points(data, source, "path")
        start = _get(data, source, "start", "f", 1).astype(np.float64)
        if start.shape != (3,):
            raise MapFileError(source, "start", "expected [x, y, heading]")
        try:
            meta = json.loads(str(_get(data, source, "meta", "U", 0)))
        except json.JSONDecodeError as exc:
            raise MapFileError(source, "meta", f"not valid JSON: {exc}") from None
        if not isinstance(meta, dict):
            raise MapFileError(source, "meta", "expected a JSON object")
    return RaceMap(occupancy, corridor, path, start, meta)


def load_map(path: Path) -> RaceMap:
    source = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise MapFileError(source, "", "no such file") from None
    except OSError as exc:
        raise MapFileError(source, "", f"cannot read: {exc.strerror}") from None
    return decode(raw, source)


def is_map_file(spec: str | Path) -> bool:
    return str(spec).lower().endswith(SUFFIX)
