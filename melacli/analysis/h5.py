"""Atomic HDF5 output of the analyses: one file per analysis, documented by a schema.

Every file carries the root attributes ``schema`` (the analysis name), ``schema_version``,
``mela_version``, ``created`` and ``config`` (a JSON string: the analysis options, the scenario
and the source run). Each dataset carries a ``doc`` attribute with its shape and meaning, taken
from the analysis module's ``SCHEMA``. Writes go to a temporary file in the same folder and are
moved into place with ``os.replace``, so an interrupted write never leaves a broken file.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from melacli import __version__

SCHEMA_VERSION = 1


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for k, v in tree.items():
        key = f"{prefix}/{k}" if prefix else k
        if isinstance(v, Mapping):
            flat |= _flatten(v, key)
        else:
            flat[key] = v
    return flat


def _as_array(v: Any) -> np.ndarray:
    if isinstance(v, (list, tuple)) and v and isinstance(v[0], str):
        return np.array(v, dtype=h5py.string_dtype())
    a = np.asarray(v)
    if a.dtype.kind == "U":
        return a.astype(h5py.string_dtype())
    return a


def write_h5(
    path: str | Path,
    name: str,
    datasets: Mapping[str, Any],
    schema: Mapping[str, str],
    config: Mapping[str, Any],
    attrs: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``datasets`` (nested dict -> groups) to ``path`` atomically.

    Every key of ``schema`` must be present and no other (so the documented layout is the
    written layout); raises ValueError otherwise.
    """
    flat = _flatten(datasets)
    missing, extra = set(schema) - set(flat), set(flat) - set(schema)
    if missing or extra:
        raise ValueError(
            f"{name}: datasets differ from the schema: missing {missing}, extra {extra}"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["schema"] = name
            f.attrs["schema_version"] = SCHEMA_VERSION
            f.attrs["mela_version"] = __version__
            f.attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            f.attrs["config"] = json.dumps(config, default=str)
            for k, v in (attrs or {}).items():
                f.attrs[k] = v
            for key, value in flat.items():
                ds = f.create_dataset(key, data=_as_array(value))
                ds.attrs["doc"] = schema[key]
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def dataset_keys(path: str | Path) -> set[str]:
    """Every dataset path in an HDF5 file (e.g. ``activation/matrix``)."""
    keys: set[str] = set()
    with h5py.File(path, "r") as f:
        f.visititems(lambda k, o: keys.add(k) if isinstance(o, h5py.Dataset) else None)
    return keys


def read_config(path: str | Path) -> dict[str, Any]:
    with h5py.File(path, "r") as f:
        return json.loads(f.attrs["config"])
