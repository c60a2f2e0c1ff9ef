"""Compact embedding of the page's figures and of plotly.js: deflate, base64, inflated in the page.

Why: the page embedded plotly.js as 4.8 MB of text and each figure's arrays as base64 inside its
JSON (x arrays repeated per trace, 200 frames per 3D viewer): 9 MB that the browser had to parse
before anything was drawn. Now

* the figures are one *payload*: a JSON document whose arrays are references ``{"$b": [offset,
  count, dtype]}`` into one binary buffer of little-endian arrays (identical arrays stored once;
  a prefix of a stored 1-D array, such as the path flown so far in each viewer frame, is a
  reference to it with a shorter count), each array stored byte-shuffled (byte planes: the slowly
  varying sign/exponent bytes of nearby values line up, which deflate compresses far better).
  ``u32 LE json length | json | zero padding to 8 | binary``, deflated (raw deflate, level 9) and
  base64'd into a ``<script type="application/octet-stream">``, which no browser executes;
* plotly.js is deflated the same way and inserted by the page's (hashed) script as an inline
  ``<script>`` whose SHA-256 is in the Content-Security-Policy: the policy stays "these hashes
  and nothing else" (no ``'unsafe-eval'``, no ``blob:``) and the browser checks that the inflated
  text is exactly the bundle that was hashed.

Base64 costs 4/3 of the deflated bytes; it is still far smaller than the text (plotly.js: 4.8 MB
-> 1.47 MB deflated -> 1.96 MB base64). The page inflates with ``DecompressionStream``
(Chromium 80, Firefox 113, Safari 16.4): no network, no library.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import json
import struct
import zlib
from typing import Any

import numpy as np
from plotly.io.json import to_json_plotly

__all__ = ["pack_figures", "unpack_figures", "deflate_b64", "inflate_b64", "plotly_js_packed", "sha256_source"]

_DTYPES = {"f8": "<f8", "f4": "<f4", "i4": "<i4", "u4": "<u4", "i2": "<i2", "u2": "<u2", "i1": "i1", "u1": "u1"}
_ALIGN = 8


def deflate_b64(data: bytes) -> str:
    """Raw deflate (level 9, window 2^15, as ``DecompressionStream("deflate-raw")`` reads) in base64."""
    c = zlib.compressobj(9, zlib.DEFLATED, -15, 9)
    return base64.b64encode(c.compress(data) + c.flush()).decode("ascii")


def sha256_source(text: str) -> str:
    """A CSP hash source of a script's text: ``'sha256-…'``."""
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode("ascii") + "'"


def _shuffle(raw: bytes, itemsize: int) -> bytes:
    if itemsize == 1:
        return raw
    return np.frombuffer(raw, dtype=np.uint8).reshape(-1, itemsize).T.tobytes()


class _Buffers:
    """The binary part: arrays appended once each (by content), prefixes of 1-D arrays shared."""

    def __init__(self):
        self.chunks: list[bytes] = []
        self.size = 0
        self.by_content: dict[tuple[str, bytes], int] = {}
        self.by_base: dict[int, tuple[int, np.ndarray]] = {}  # id(base array) -> (offset, base)

    def _append(self, dtype: str, a: np.ndarray) -> int:
        raw = a.tobytes()
        key = (dtype, raw)
        off = self.by_content.get(key)
        if off is None:
            off = self.size
            blob = _shuffle(raw, a.itemsize)
            pad = (-len(blob)) % _ALIGN
            self.chunks.append(blob + b"\0" * pad)
            self.size += len(blob) + pad
            self.by_content[key] = off
        return off

    def ref(self, a: np.ndarray) -> dict:
        code = next((c for c, d in _DTYPES.items() if np.dtype(d) == a.dtype.newbyteorder("<")
                     or np.dtype(d) == a.dtype), None)
        if code is None:
            a, code = a.astype("<f8"), "f8"
        a = np.ascontiguousarray(a, dtype=_DTYPES[code])
        base = a.base if isinstance(a.base, np.ndarray) else None
        if (base is not None and a.ndim == 1 and base.ndim == 1 and base.dtype == a.dtype
                and base.flags.c_contiguous and a.__array_interface__["data"][0] == base.__array_interface__["data"][0]):
            # A prefix view of a 1-D array: store the whole array once and point into it (the
            # page reads each byte plane of the first `count` of `base count` elements).
            entry = self.by_base.get(id(base))
            if entry is None or entry[1] is not base:
                entry = (self._append(code, base), base)
                self.by_base[id(base)] = entry
            return {"$b": [entry[0], int(a.size), code, int(base.size)]}
        return {"$b": [self._append(code, a.ravel()), int(a.size), code, int(a.size)]}


def _walk(obj: Any, buf: _Buffers) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "fiu" and obj.ndim == 1:
            return buf.ref(obj)
        return obj.tolist()
    if isinstance(obj, dict):
        if set(obj) >= {"dtype", "bdata"} and obj.get("dtype") in _DTYPES and "shape" not in obj:
            a = np.frombuffer(base64.b64decode(obj["bdata"]), dtype=_DTYPES[obj["dtype"]])
            return buf.ref(a)
        return {k: _walk(v, buf) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_walk(v, buf) for v in obj]
    return obj


def pack_figures(figures: list[dict]) -> str:
    """The figures (plotly JSON dicts; 1-D typed arrays ``{dtype, bdata}`` and numpy arrays) as
    the page's payload, base64 text (layout in the module docstring)."""
    buf = _Buffers()
    doc = _walk(figures, buf)
    text = to_json_plotly(doc).encode("utf-8")
    head = struct.pack("<I", len(text)) + text
    head += b"\0" * ((-len(head)) % _ALIGN)
    return deflate_b64(head + b"".join(buf.chunks))


@functools.lru_cache(maxsize=1)
def plotly_js_packed() -> tuple[str, str]:
    """(plotly.js deflated in base64, the CSP hash of its text)."""
    from plotly.offline import get_plotlyjs

    js = get_plotlyjs()
    return deflate_b64(js.encode("utf-8")), sha256_source(js)


def inflate_b64(text: str) -> bytes:
    """Inverse of :func:`deflate_b64`."""
    return zlib.decompress(base64.b64decode(text), -15)


def unpack_figures(text: str) -> list[dict]:
    """The figures of a payload written by :func:`pack_figures`, arrays as numpy arrays: the
    Python twin of the page's reader (``report.js``), for tests and for anyone reading a page."""
    data = inflate_b64(text)
    (n,) = struct.unpack_from("<I", data)
    start = 4 + n + (-(4 + n)) % _ALIGN
    binary = memoryview(data)[start:]

    def hook(d: dict):
        if set(d) == {"$b"}:
            off, count, code, base = d["$b"]
            dt = np.dtype(_DTYPES[code])
            planes = np.frombuffer(binary, dtype=np.uint8, count=base * dt.itemsize, offset=off)
            raw = planes.reshape(dt.itemsize, base)[:, :count].T.copy()
            return raw.view(dt).ravel()
        return d

    return json.loads(bytes(data[4:4 + n]).decode("utf-8"), object_hook=hook)
