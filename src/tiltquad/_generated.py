"""The exact Jacobians as generated Python, cached on disk so a new process needs no SymPy.

:func:`tiltquad.symbolic.jacobian_code` differentiates the symbolic twin and prints the non-zero
entries of ``A`` and ``B`` as one Python function of plain floats (common subexpressions
eliminated, ``math`` functions). That source is stored in the private cache folder of
:func:`tiltquad.compiled.cache.private_cache` under a key of the generator's sources and SymPy's
version; later processes ``exec`` it directly (a few ms instead of about 1.5 s of SymPy). The
numbers are those of the lambdified SymPy expressions: the source is exactly what
``sympy.lambdify`` would compile.

Two files per key: ``jacobian-<key>-<sha>.py`` (the source, named after the first 16 hex digits
of its SHA-256) and ``jacobian-<key>.json`` (format, sizes, the returned entries and the full
SHA-256), written in that order, each atomically, so the metadata always names a complete source.
The source is read, hashed and compared with the recorded digest, and only those checked bytes
are executed (nothing is read twice, so nothing can be swapped in between). A missing, stale,
corrupt or altered entry is regenerated (an altered one with a warning) and never executed.
"""

from __future__ import annotations

import functools
import importlib.metadata
import json
import re
import warnings
from pathlib import Path

from ._io import atomic_write_bytes, atomic_write_text
from .compiled.cache import CacheIntegrityError, digest_of, private_cache, read_regular, read_verified, sha256
from .compiled.pycode import model_jacobian_from

__all__ = ["model_jacobian", "full_model_jacobian"]

_FORMAT = 2
_N, _M = 12, 8
#: The generated Jacobians: kind -> (file prefix, rows n, columns of B m, generator in symbolic).
#: ``"full"``: the ``"full"`` fidelity, B over ``[u, u_rate, alpha_accel]`` (8 + 8 + 4 = 20).
_KINDS = {"model": ("jacobian", _N, _M, "model_jacobian_code"),
          "full": ("fidelity-jacobian", _N, 20, "full_jacobian_code")}


def _key() -> str:
    here = Path(__file__).resolve().parent
    # what the generated source depends on
    files = [here / name for name in ("symbolic.py", "state.py", "_generated.py")]
    return digest_of(files, f"format {_FORMAT} sympy {importlib.metadata.version('sympy')}")[:20]


def _read_entry(root: Path, key: str, kind: str = "model") -> tuple[str, list[int], Path] | None:
    """``(source, index, path)`` of the cached entry if it is complete and its source matches its
    recorded SHA-256; None if there is none (or it is stale or corrupt); a warning if it was altered."""
    prefix, n, m, _ = _KINDS[kind]
    try:
        meta = json.loads(read_regular(root / f"{prefix}-{key}.json", 1 << 20))
    except (OSError, ValueError):
        return None  # missing or corrupt: regenerate
    n_entries = n * n + n * m
    if not isinstance(meta, dict) or meta.get("format") != _FORMAT or meta.get("n") != n or meta.get("m") != m:
        return None
    index, digest = meta.get("index"), meta.get("sha256")
    if (not isinstance(index, list) or not all(type(i) is int and 0 <= i < n_entries for i in index)
            or not isinstance(digest, str) or not re.fullmatch(r"[0-9a-f]{64}", digest)):
        return None
    path = root / f"{prefix}-{key}-{digest[:16]}.py"
    try:
        source = read_verified(path, digest).decode("utf-8")
    except CacheIntegrityError as exc:
        warnings.warn(f"tiltquad: {exc}; not executed, regenerating it", RuntimeWarning, stacklevel=4)
        path.unlink(missing_ok=True)
        return None
    except (OSError, UnicodeDecodeError):
        return None
    return source, index, path


def _cached_source(kind: str = "model") -> tuple[str, list[int], Path | None]:
    """``(source, index, path)`` of the generated Jacobian of ``kind`` (:data:`_KINDS`), from the
    cache or generated now (and cached); ``path`` is None where no private cache folder exists."""
    prefix, n, m, generator = _KINDS[kind]
    key = _key()
    try:
        root = private_cache()
    except OSError:
        root = None  # nowhere private to cache: generate in memory
    if root is not None:
        entry = _read_entry(root, key, kind)
        if entry is not None:
            return entry
    from . import symbolic

    source, index = getattr(symbolic, generator)()
    if root is None:
        return source, index, None
    data = source.encode("utf-8")
    digest = sha256(data)
    path = root / f"{prefix}-{key}-{digest[:16]}.py"
    try:
        atomic_write_bytes(path, data)
        atomic_write_text(root / f"{prefix}-{key}.json",
                          json.dumps({"format": _FORMAT, "n": n, "m": m, "index": index, "sha256": digest}))
    except OSError:
        pass  # an unwritable cache only costs speed
    return source, index, path


@functools.lru_cache(maxsize=None)
def model_jacobian():
    """``jac(x, u, params, wind=None) -> (A, B)``: exact ``∂f/∂x`` (12, 12) and ``∂f/∂u`` (12, 8)
    of :func:`tiltquad.model.dynamics` at one point (``x`` (12,), ``u`` (8,), ``wind`` (3,) or
    None), float64 (:func:`tiltquad.compiled.pycode.model_jacobian_from` of the cached source)."""
    source, index, path = _cached_source()
    return model_jacobian_from(source, index, filename=str(path or "<tiltquad-jacobian>"))


@functools.lru_cache(maxsize=None)
def full_model_jacobian():
    """``jac(x, w, full_params, wind) -> (A, B)`` of the ``"full"`` fidelity
    (:func:`tiltquad.symbolic.rhs_full`) at one point: ``x`` 12 floats, ``w = [u, u_rate,
    alpha_accel]`` 20 floats, ``full_params`` the 12 model parameters of
    :data:`~tiltquad.state.MODEL_PARAM_NAMES` then ``JM_t``, ``wind`` 3 floats (m/s); ``A`` (12,
    12) and ``B`` (12, 20) float64, exact to rounding (the cached source of
    :func:`tiltquad.symbolic.full_jacobian_code`)."""
    from .compiled.pycode import load_jacobian_code

    source, index, path = _cached_source("full")
    return load_jacobian_code(source, index, _N, 20, filename=str(path or "<tiltquad-full-jacobian>"))
