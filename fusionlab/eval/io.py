"""Boxes on disk: one JSON file ``{sample_key: {field: list}}`` in the evaluator's format.

Arrays become (nested) lists; NaN (e.g. an unknown velocity) is written as ``null`` so the file
is strict JSON, and read back as NaN. A name ending in ``.gz`` is gzip-compressed (a job's saved
predictions); floats are written as Python's shortest repr, so a file reads back bit for bit. Text fields (``name``, ``attribute``) load as object
arrays, integer fields (``num_pts``, ``occluded``) as int64, everything else as float64.
"""

from __future__ import annotations

import gzip
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

TEXT_FIELDS = ("name", "attribute")
INT_FIELDS = ("num_pts", "occluded")
# Trailing shapes of the 2D fields, so empty samples load with the right shape.
SHAPES = {"center": (3,), "size": (3,), "velocity": (2,), "bbox": (4,), "dimensions": (3,),
          "location": (3,)}


def sample_field(boxes: Mapping, key, name: str, kind: str, tail: tuple = (), n: int | None = None,
                 dtype=np.float64, default=None, finite: bool = False) -> np.ndarray:
    """One field of one sample's boxes as an array of shape ``(N, *tail)``, or a ValueError
    naming the sample and field (the one validator both evaluators use).

    ``n`` pins the row count; ``default`` fills a missing field (needs ``n``); ``finite``
    refuses NaN and inf.
    """
    if name not in boxes:
        if default is not None and n is not None:
            return np.full((n, *tail), default, dtype=dtype)
        raise ValueError(f"{kind} sample {key!r}: missing field {name!r}")
    try:
        arr = np.asarray(boxes[name], dtype=dtype)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{kind} sample {key!r}: field {name!r} is not "
                         f"{np.dtype(dtype).name}: {err}") from None
    if arr.size == 0:
        arr = arr.reshape((0, *tail))
    if arr.ndim != 1 + len(tail) or arr.shape[1:] != tail or (n is not None and len(arr) != n):
        want = f"({n if n is not None else 'N'}{''.join(f', {t}' for t in tail)})"
        raise ValueError(f"{kind} sample {key!r}: field {name!r} has shape {arr.shape}, "
                         f"expected {want}")
    if finite and not np.all(np.isfinite(arr)):
        raise ValueError(f"{kind} sample {key!r}: field {name!r} has NaN or inf")
    return arr


def _to_json(value):
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, list):
        return [_to_json(v) for v in value]
    return value


def save_boxes(path: str | Path, boxes: Mapping) -> None:
    """Write ``{sample_key: {field: array}}`` to ``path`` (atomic: temp file + rename)."""
    path = Path(path)
    out = {}
    for key, fields in boxes.items():
        if not isinstance(fields, Mapping):
            raise ValueError(f"save_boxes: sample {key!r} is not a dict of arrays")
        row = {}
        for name, arr in fields.items():
            arr = np.asarray(arr)
            if name in TEXT_FIELDS or arr.dtype.kind in "OUS":
                row[name] = [str(x) for x in arr.tolist()]
            else:
                row[name] = _to_json(arr.tolist())
        out[str(key)] = row
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    text = json.dumps(out, allow_nan=False)
    if path.suffix == ".gz":
        tmp.write_bytes(gzip.compress(text.encode(), compresslevel=6, mtime=0))
    else:
        tmp.write_text(text)
    os.replace(tmp, path)


def load_boxes(path: str | Path) -> dict[str, dict[str, np.ndarray]]:
    """Read a file written by ``save_boxes`` (or by hand in the same format)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
        data = json.loads((gzip.decompress(raw) if path.suffix == ".gz" else raw).decode("utf-8"))
    except FileNotFoundError:
        raise ValueError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: is a folder, not a boxes file") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"{path}: not UTF-8 text (byte {err.start}), so not a JSON boxes file") from None
    except (OSError, EOFError) as err:  # gzip's BadGzipFile is an OSError; a truncated one EOFError
        raise ValueError(f"{path}: cannot be read ({getattr(err, 'strerror', None) or err})") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected an object {{sample_key: {{field: list}}}}")
    out = {}
    for key, fields in data.items():
        if not isinstance(fields, dict):
            raise ValueError(f"{path}: sample {key!r} is not an object of fields")
        row = {}
        for name, values in fields.items():
            try:
                if name in TEXT_FIELDS:
                    arr = np.array([str(v) for v in values], dtype=object)
                elif name in INT_FIELDS:
                    arr = np.array(values, dtype=np.int64)
                else:
                    arr = np.array(values, dtype=np.float64)  # None -> nan
                    if arr.size == 0 and name in SHAPES:
                        arr = arr.reshape((0, *SHAPES[name]))
            except (TypeError, ValueError) as err:
                raise ValueError(f"{path}: sample {key!r} field {name!r}: {err}") from None
            row[name] = arr
        out[key] = row
    return out
