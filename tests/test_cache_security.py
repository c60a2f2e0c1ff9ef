"""The compile cache is private and every cached artefact is verified before it is loaded (issue 9,
finding 2; DESIGN.md §7).

A planted shared library here carries a constructor that writes a marker file when the library is
loaded: a marker that never appears proves the library was never mapped. Builds use a cheap variant
(-O0, libm sin/cos: ~0.1 s of gcc once the C is generated) instead of the tuned 8 s one; it goes
through the same ``_load_or_build`` path as every kernel (the open-loop one and the batched closed loop's).
Every test points ``TILTQUAD_CACHE``/``HOME`` and the temporary folder at its own folders, so the
real cache is never touched.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

import tiltquad as tq
from tiltquad import _generated
from tiltquad.compiled import c_source, loader, pycode, toolchain
from tiltquad.compiled.cache import DIGESTS, private_cache
from tiltquad.compiled.c_model import Trig
from tiltquad.compiled.kernel import LIB, SRC, Backend
from tiltquad.state import MODEL_PARAM_NAMES

P0 = tq.VehicleParams.default()
CHEAP = toolchain.Variant(Trig.LIBM, ("-O0", "-fPIC", "-shared", "-std=gnu11"))
UID = os.getuid() if hasattr(os, "getuid") else None

pytestmark = pytest.mark.skipif(UID is None, reason="POSIX ownership and modes only")


def mode(path) -> int:
    return stat.S_IMODE(os.lstat(path).st_mode)


def sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@pytest.fixture(autouse=True)
def isolated(tmp_path, monkeypatch):
    """Own cache, home and temporary folder (``tmp_path/tmp``, private like ``/tmp/pytest-of-*``)."""
    monkeypatch.setenv("TILTQUAD_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.delenv("TILTQUAD_BACKEND", raising=False)
    (tmp_path / "tmp").mkdir(mode=0o700)
    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(tmp_path / "tmp"))
    return tmp_path


@pytest.fixture(scope="module")
def compiler():
    cc = toolchain.find_compiler(os.environ.get("CC"))
    if cc is None:
        pytest.skip("no C compiler: nothing compiled is cached")
    return cc


@pytest.fixture(scope="module")
def planted(compiler, tmp_path_factory):
    """``(library, marker)``: a shared library whose constructor writes ``marker`` when loaded."""
    d = tmp_path_factory.mktemp("planted")
    marker = d / "constructor-ran"
    src = d / "evil.c"
    src.write_text('#include <stdio.h>\n'
                   '__attribute__((constructor)) static void planted(void)\n'
                   f'{{ FILE *f = fopen({json.dumps(str(marker))}, "w"); if (f) {{ fputs("ran", f); fclose(f); }} }}\n'
                   'int tq_abi_version(void) { return ' + c_source.ABI_VERSION + '; }\n')
    lib = d / "evil.so"
    subprocess.run([*compiler[0], "-shared", "-fPIC", "-o", str(lib), str(src)], check=True, capture_output=True)
    # it is live: loading it (in another process) runs the constructor
    subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(lib)!r})"], check=True)
    assert marker.read_text() == "ran"
    marker.unlink()
    return lib, marker


@pytest.fixture(scope="module")
def warm(compiler, tmp_path_factory):
    """``(cache root, kernel)``: one cheap build, reused by the tests of this module."""
    root = tmp_path_factory.mktemp("warm-cache")
    k = loader.load_variant(CHEAP, cache=root)
    assert k.compiled and k.path.parent == root
    return root, k


def same_numbers(k, ref) -> None:
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, (5, 12))
    u = np.concatenate([np.full(4, 0.6 * P0.omega_max), rng.uniform(-0.3, 0.3, 4)])
    np.testing.assert_array_equal(k.dynamics(x, u, P0), ref.dynamics(x, u, P0))


# ---------------------------------------------------------------------------- the private folder
def test_new_cache_folders_are_created_with_mode_0700(isolated, monkeypatch):
    got = private_cache()
    assert got == isolated / "cache" and mode(got) == 0o700 and os.stat(got).st_uid == UID
    monkeypatch.delenv("TILTQUAD_CACHE")  # the default, ~/.cache/tiltquad
    got = private_cache()
    assert got == isolated / "home" / ".cache" / "tiltquad" and mode(got) == 0o700


def _unsafe(kind: str, base):
    """A folder that must not be used as a cache, and the phrase of the warning that refuses it."""
    d = base / f"unsafe-{kind}"
    if kind == "world-writable":
        d.mkdir()
        os.chmod(d, 0o777)
        return d, "writable by group or others"
    if kind == "group-writable":
        d.mkdir()
        os.chmod(d, 0o770)
        return d, "writable by group or others"
    if kind == "other-owner":
        d.mkdir(mode=0o700)
        os.chown(d, 65534, 65534)
        return d, "owned by uid 65534"
    if kind == "symlink":
        (base / "elsewhere").mkdir(mode=0o700)
        d.symlink_to(base / "elsewhere")
        return d, "symbolic link"
    if kind == "foreign-link":  # another user's link in a sticky shared folder: theirs to swap after the check
        (base / "shared").mkdir()
        os.chmod(base / "shared", 0o1777)
        (base / "mine").mkdir(mode=0o700)
        (base / "shared" / "link").symlink_to(base / "mine")
        os.lchown(base / "shared" / "link", 65534, 65534)
        return base / "shared" / "link" / "cache", "link owned by uid 65534"
    if kind == "foreign-link-behind-own-link":  # my link -> another user's link -> my folder
        (base / "shared").mkdir()
        os.chmod(base / "shared", 0o1777)
        (base / "mine").mkdir(mode=0o700)
        (base / "shared" / "evil").symlink_to(base / "mine")
        os.lchown(base / "shared" / "evil", 65534, 65534)
        (base / "ours").symlink_to(base / "shared" / "evil")
        return base / "ours" / "cache", "shared/evil is a symbolic link owned by uid 65534"
    if kind == "open-parent":
        (base / "open").mkdir()
        os.chmod(base / "open", 0o777)  # not sticky: anyone may rename the cache away and plant one
        d = base / "open" / "cache"
        d.mkdir(mode=0o700)
        return d, "below a folder others can change"
    raise AssertionError(kind)


@pytest.mark.parametrize("kind", ["world-writable", "group-writable", "other-owner", "symlink", "open-parent",
                                  "foreign-link", "foreign-link-behind-own-link"])
def test_an_unsafe_cache_named_by_the_environment_is_refused(isolated, monkeypatch, kind):
    if kind.startswith(("other-owner", "foreign-link")) and UID != 0:
        pytest.skip("only root can give a folder to another user")
    bad, why = _unsafe(kind, isolated)
    monkeypatch.setenv("TILTQUAD_CACHE", str(bad))
    with pytest.warns(RuntimeWarning, match=f"cache folder {bad} is refused: .*{why}"):
        got = private_cache()
    assert got == isolated / "tmp" / f"tiltquad-cache-{UID}" and mode(got) == 0o700
    assert private_cache() == got  # remembered: no second warning, no second folder


@pytest.mark.parametrize("kind", ["world-writable", "other-owner"])
def test_a_planted_fallback_folder_is_refused_and_its_library_never_loaded(isolated, warm, planted, kind):
    """Finding 2: the cache is not writable, and ``$TMPDIR/tiltquad-cache-<uid>`` already exists,
    world-writable or another user's, holding an entry for the right key with a planted library
    (its digest recorded too: whoever owns the folder can write that as well)."""
    if kind == "other-owner" and UID != 0:
        pytest.skip("only root can give a folder to another user")
    root, ref = warm
    lib, marker = planted
    fixed = isolated / "tmp" / f"tiltquad-cache-{UID}"
    entry = fixed / ref.path.name
    shutil.copytree(ref.path, entry)
    shutil.copyfile(lib, entry / LIB)
    (entry / DIGESTS).write_text(json.dumps({"sha256": {LIB: sha256(lib)}}))
    if kind == "world-writable":
        os.chmod(fixed, 0o777)
    else:
        for p in (fixed, entry, *entry.iterdir()):
            os.chown(p, 65534, 65534)
    (isolated / "a-file").write_text("not a folder")
    before = toolchain.compile_count()
    with pytest.warns(RuntimeWarning, match=f"not writable; using .*tiltquad-cache-{UID}-.* is refused"):
        k = loader.load_variant(CHEAP, cache=isolated / "a-file" / "cache")
    assert not marker.exists()
    fresh = k.path.parent
    assert fresh != fixed and fresh.parent == isolated / "tmp" and fresh.name.startswith(f"tiltquad-cache-{UID}-")
    assert mode(fresh) == 0o700 and os.stat(fresh).st_uid == UID
    assert k.compiled and toolchain.compile_count() == before + 1
    same_numbers(k, ref)


def test_no_safe_temporary_folder_means_no_cache(isolated, monkeypatch, compiler):
    bad_tmp = isolated / "bad-tmp"
    bad_tmp.mkdir()
    os.chmod(bad_tmp, 0o777)  # world-writable and not sticky
    monkeypatch.setattr(tempfile, "gettempdir", lambda: str(bad_tmp))
    (isolated / "a-file").write_text("not a folder")
    monkeypatch.setenv("TILTQUAD_CACHE", str(isolated / "a-file" / "cache"))
    with pytest.raises(OSError, match="no private cache folder.*bad-tmp is writable by group or others"):
        private_cache()
    with pytest.warns(RuntimeWarning, match="numpy fallback.*no private cache folder"):
        k = loader.load_kernel(reload=True)
    assert k.backend is Backend.NUMPY
    assert list(bad_tmp.iterdir()) == []
    assert _generated._cached_source()[2] is None  # the Jacobian is generated in memory only


# ---------------------------------------------------------------------------- verified artefacts
def test_a_build_records_the_digests_of_its_library_and_source(warm):
    _, k = warm
    table = json.loads((k.path / DIGESTS).read_text())["sha256"]
    assert table == {LIB: sha256(k.path / LIB), SRC: sha256(k.path / SRC)}
    assert mode(k.path) == 0o700
    assert not [p for p in k.path.parent.iterdir() if p.name.startswith(".load-")]  # loaded copies unlinked


def test_a_tampered_library_is_refused_and_rebuilt(isolated, warm, planted):
    root, ref = warm
    lib, marker = planted
    cache = isolated / "cache"
    shutil.copytree(root, cache)
    so = cache / ref.path.name / LIB
    so.write_bytes(lib.read_bytes())  # a loadable library, but not the one recorded
    before = toolchain.compile_count()
    with pytest.warns(RuntimeWarning, match="tiltquad_kernel.so does not match its recorded SHA-256; not loaded"):
        k = loader.load_variant(CHEAP)
    assert not marker.exists()
    assert k.compiled and toolchain.compile_count() == before + 1 and k.path == cache / ref.path.name
    assert sha256(so) == json.loads((k.path / DIGESTS).read_text())["sha256"][LIB]
    same_numbers(k, ref)
    again = loader.load_variant(CHEAP)  # the rebuilt entry verifies: loaded without a compile
    assert not again.compiled and toolchain.compile_count() == before + 1
    same_numbers(again, ref)


def test_a_library_without_recorded_digest_is_not_loaded(isolated, warm, planted):
    root, ref = warm
    lib, marker = planted
    cache = isolated / "cache"
    shutil.copytree(root, cache)
    shutil.copyfile(lib, cache / ref.path.name / LIB)
    (cache / ref.path.name / DIGESTS).unlink()
    with pytest.warns(RuntimeWarning, match="no recorded SHA-256"):
        k = loader.load_variant(CHEAP)
    assert not marker.exists() and k.compiled
    same_numbers(k, ref)


def test_a_tampered_jacobian_source_is_not_executed_and_is_regenerated(isolated, monkeypatch):
    source, index, path = _generated._cached_source()  # generates and caches (~1.5 s of SymPy)
    cache = isolated / "cache"
    assert path.parent == cache and path.read_text() == source
    meta = json.loads((cache / f"jacobian-{_generated._key()}.json").read_text())
    assert meta["sha256"] == sha256(path) and meta["index"] == index
    marker = isolated / "jacobian-code-ran"
    tampered = source + f"\nopen({str(marker)!r}, 'w').write('ran')\n"
    path.write_text(tampered)
    with pytest.warns(RuntimeWarning, match="does not match its recorded SHA-256; not executed"):
        again, index2, path2 = _generated._cached_source()
    assert not marker.exists()
    # regenerated (SymPy's dummy names differ from one generation to the next) and recorded afresh
    assert again != tampered and "jacobian-code-ran" not in again and index2 == index
    meta = json.loads((cache / f"jacobian-{_generated._key()}.json").read_text())
    assert path2.read_text() == again and meta["sha256"] == sha256(path2)
    jac = pycode.load_jacobian_code(again, index2, 12, 8)
    x, u = np.full(12, 0.1), np.concatenate([np.full(4, 500.0), np.full(4, 0.05)])
    args = ([getattr(P0, k) for k in MODEL_PARAM_NAMES], [0.5, 0.0, -0.2])
    for a, b in zip(jac(x.tolist(), u.tolist(), *args), _generated.model_jacobian()(x, u, P0, [0.5, 0.0, -0.2])):
        np.testing.assert_array_equal(a, b)

    def no_sympy():
        raise AssertionError("regenerated although the cache entry is valid")

    monkeypatch.setattr("tiltquad.symbolic.model_jacobian_code", no_sympy)
    assert _generated._cached_source() == (again, index, path2)  # now read from the cache


def test_the_compile_notice_comes_only_when_a_build_must_be_compiled(compiler, isolated):
    """``on_compile`` (Monte Carlo's "compiling the ... (first use, ~8 s)" line) fires before a
    real compile and not when the cache serves the library."""
    from tiltquad.compiled.kernel import Backend

    root = isolated / "notice-cache"
    said: list[str] = []
    args = dict(backend=Backend.C, explicit=True, root=root, what="the test kernel", on_compile=said.append)
    k = loader.load_compiled(("notice", str(root)), lambda: [CHEAP], reload=True, **args)
    assert k.compiled and said == ["the test kernel"]
    again = loader.load_compiled(("notice", str(root)), lambda: [CHEAP], reload=True, **args)
    assert not again.compiled and said == ["the test kernel"]


def test_the_fallback_folder_is_removed_at_exit_only_by_the_process_that_made_it(tmp_path):
    """A forked child inherits the exit hook: it removed its parent's live fallback cache."""
    from tiltquad.compiled.cache import _remove_own

    d = tmp_path / "fallback"
    d.mkdir()
    _remove_own(d, os.getpid() + 1)  # another process's exit (a forked child)
    assert d.exists()
    _remove_own(d, os.getpid())
    assert not d.exists()


def test_a_users_own_links_to_their_folders_are_fine(isolated, monkeypatch):
    """The walk follows links by hand: a home reached through the user's own link (and a link to
    a link) is still a private cache."""
    (isolated / "real").mkdir(mode=0o700)
    (isolated / "hop").symlink_to(isolated / "real")
    (isolated / "home-link").symlink_to(isolated / "hop")
    monkeypatch.setenv("TILTQUAD_CACHE", str(isolated / "home-link" / "cache"))
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = private_cache()
    assert got == isolated / "home-link" / "cache" and (isolated / "real" / "cache").is_dir()
