"""The package's public names: curated, imported on first use (PEP 562), each the object of the
module that defines it."""

from __future__ import annotations

import importlib
import subprocess
import sys

import tiltquad as tq


def test_every_exported_name_resolves_to_its_defining_module():
    for name in tq.__all__:
        value = getattr(tq, name)
        where = tq._WHERE[name]
        module, _, attr = where.partition(":")
        assert value is getattr(importlib.import_module(module, "tiltquad"), attr or name), name
    assert set(tq.__all__) <= set(dir(tq)) and "sim" in dir(tq) and tq.AllocationMethod.__name__ == "Method"


def test_star_import_gives_the_curated_names():
    ns: dict = {}
    exec("from tiltquad import *", ns)
    assert set(tq.__all__) <= set(ns) and callable(ns["simulate"])


def test_a_submodule_import_never_hides_the_function_of_the_same_name():
    """``import tiltquad.trim`` binds the module as ``tiltquad.trim``; the function stays."""
    code = ("import tiltquad.trim, tiltquad.linearize, tiltquad.montecarlo, tiltquad as tq; "
            "import sys; sys.exit(0 if all(callable(f) and not isinstance(f, type(sys)) "
            "for f in (tq.trim, tq.linearize, tq.montecarlo)) else 1)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_submodules_are_attributes_whatever_was_imported_before():
    """In a fresh process (in this one everything is imported already): tq.control.schedule and
    tq.compiled.cache raised AttributeError after a plain ``import tiltquad``."""
    code = ("import tiltquad as tq; tq.control.schedule.GainSchedule; tq.compiled.cache.private_cache; "
            "tq.sim.faults.RotorFailure; tq.sim.batch.c_backend; tq.report.static.build_static; "
            "tq.envelope.wrench; tq.robustness; tq.montecarlo; tq.control.allocation.strict\n"
            "for bad in ('nosuch', 'sim.nosuch'):\n"
            "    obj, name = (tq.sim, 'nosuch') if '.' in bad else (tq, bad)\n"
            "    try:\n        getattr(obj, name)\n    except AttributeError:\n        pass\n"
            "    else:\n        raise SystemExit(bad)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-500:]


def test_import_is_light_and_the_plot_worker_needs_no_scipy():
    """``import tiltquad`` imported everything (SciPy, the controllers: ~0.8 s); the plotting
    worker of ``tiltquad simulate`` paid for it too."""
    code = ("import sys, tiltquad; import tiltquad.report.static; "
            "heavy = [m for m in ('scipy', 'sympy', 'plotly', 'control', 'tiltquad.control', 'tiltquad.sim') "
            "if m in sys.modules]; print(heavy); sys.exit(1 if heavy else 0)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout


def test_no_module_switches_matplotlibs_backend():
    """The library's figures are plain Figures (tiltquad._figures): no module calls
    ``matplotlib.use`` (it switched a notebook's backend for good) or pyplot's ``rcdefaults``."""
    import ast
    from pathlib import Path

    root = Path(tq.__file__).parent
    calls = []
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                    and node.func.attr in ("use", "rcdefaults", "switch_backend") \
                    and isinstance(node.func.value, ast.Name) and node.func.value.id in ("matplotlib", "plt", "mpl"):
                calls.append(f"{path.relative_to(root)}:{node.lineno}")
    assert calls == []
