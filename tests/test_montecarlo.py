"""Monte Carlo campaigns: strict uncertainty files, reproducible samples whatever the chunking and
the workers, resumable output folders that refuse foreign chunks, statistics, Dask, the command."""

from __future__ import annotations

import importlib
import io
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import tomli_w

import tiltquad as tq
from helpers import run_cli
from tiltquad.montecarlo import MonteCarloError, MonteCarloWarning, UncertaintyError
from tiltquad.sim.progress import Progress

# the module itself, even once `tiltquad.montecarlo` is also exported as the function
mc = importlib.import_module("tiltquad.montecarlo")
# these campaigns fly lqr on purpose (their tables are lqr's): its documented warning about the
# steady wind of uncertainty-default is tested in test_montecarlo_defaults.py
pytestmark = pytest.mark.filterwarnings("ignore::tiltquad.montecarlo.campaign.NoIntegralActionWarning")

P = tq.VehicleParams.default()
# short flights keep every campaign well under a second with the loop engine
FAST = dict(uncertainty=None, seed=7, t_final=0.2, plots=False, controller="lqr")  # the tables below are lqr's


def same_table(a, b) -> bool:
    """Bitwise equality of two result tables (NaN included), column by column."""
    if a.column_names != b.column_names or a.num_rows != b.num_rows:
        return False
    for c in a.column_names:
        x = a.column(c).to_numpy(zero_copy_only=False)
        y = b.column(c).to_numpy(zero_copy_only=False)
        if x.dtype.kind == "f":
            if not np.array_equal(x.view(np.int64), y.view(np.int64)):
                return False
        elif not np.array_equal(x, y):
            return False
    return True


# ============================================================================ uncertainty files
def write(tmp_path, data, name="u.toml"):
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data) if isinstance(data, dict) else data)
    return path


def test_default_preset_round_trip_and_hash():
    u = tq_unc = mc.Uncertainty.preset()
    assert [k for k, _ in u.params] == ["m", "kp", "b", "Jxx", "Jyy", "Jzz", "kdx", "kdy", "kdz"]
    assert dict(u.initial)["phi"].get("half_width") == pytest.approx(math.radians(5.0), rel=1e-15)
    assert u.wind_disc == 2.0 and u.has_wind
    again = mc.Uncertainty.from_dict(json.loads(json.dumps(u.to_dict())))
    assert again == tq_unc and again.sha256() == u.sha256()
    # comments and key order do not change the hash; a value does
    d = u.to_dict()
    d["params"] = dict(reversed(list(d["params"].items())))
    assert mc.Uncertainty.from_dict(d).sha256() == u.sha256()
    d["params"]["m"]["rel"] = 0.06
    assert mc.Uncertainty.from_dict(d).sha256() != u.sha256()


def test_file_forms(tmp_path):
    text = """
description = "every form"
[params]
m = {dist = "normal", rel_std = 0.05, rel_bounds = [-0.1, 0.1]}
kp = {dist = "uniform", low = 8.0e-6, high = 9.0e-6}
b = {dist = "lognormal", sigma = 0.1}
l = {dist = "normal", mean = 0.17, std = 0.001, bounds = [0.169, 0.171]}
kdx = {dist = "uniform", half_width = 0.05}
[initial]
theta_deg = {dist = "normal", std = 2.0, bounds = [-5.0, 5.0]}
zE = {dist = "uniform", low = -0.1, high = 0.3}
[wind]
x = {dist = "normal", std = 1.0}
z = {dist = "uniform", half_width = 0.5}
"""
    u = mc.load_uncertainty(write(tmp_path, text))
    assert u.columns() == ("param_m", "param_l", "param_kp", "param_b", "param_kdx", "dx0_theta", "dx0_zE",
                           "wind_x", "wind_y", "wind_z")
    th = dict(u.initial)["theta"]
    assert th.bounds == pytest.approx((-math.radians(5), math.radians(5)), rel=1e-15)
    s = mc.draw_samples(u, P, np.zeros(12), seed=1, start=0, stop=4000)
    m, l, kp, b = (s.inputs[f"param_{k}"] for k in ("m", "l", "kp", "b"))
    assert m.min() >= 0.68 * 0.9 and m.max() <= 0.68 * 1.1
    # normal truncated at +-2 sigma: std = sigma sqrt(1 - 4 phi(2) / (2 Phi(2) - 1)) = 0.8796 sigma
    phi2, Phi2 = math.exp(-2) / math.sqrt(2 * math.pi), 0.5 * (1 + math.erf(2 / math.sqrt(2)))
    assert np.std(m) == pytest.approx(0.05 * 0.68 * math.sqrt(1 - 4 * phi2 / (2 * Phi2 - 1)), rel=0.04)
    assert l.min() >= 0.169 and l.max() <= 0.171
    assert kp.min() >= 8e-6 and kp.max() <= 9e-6
    assert abs(np.median(b) / P.b - 1) < 0.01 and np.std(np.log(b)) == pytest.approx(0.1, rel=0.05)
    assert np.abs(s.inputs["dx0_theta"]).max() <= math.radians(5)
    assert np.all(s.inputs["wind_y"] == 0) and np.abs(s.inputs["wind_z"]).max() <= 0.5
    assert np.array_equal(s.dx0[:, 4], s.inputs["dx0_theta"]) and np.array_equal(s.dx0[:, 11], s.inputs["dx0_zE"])


def test_truncated_normal_is_the_conditioned_distribution():
    """Bounds truncate (inverse CDF on the bounded range), they do not clip: no mass on the bounds,
    and the mean of N(0, 1) on [0, inf) is sqrt(2/pi)."""
    u = mc.Uncertainty.from_dict({"initial": {"xE": {"dist": "normal", "std": 1.0, "bounds": [0.0, 1e9]}}})
    x = mc.draw_samples(u, P, np.zeros(12), seed=0, start=0, stop=20000).inputs["dx0_xE"]
    assert x.min() > 0 and np.mean(x) == pytest.approx(math.sqrt(2 / math.pi), rel=0.02)


def test_disc_wind_uniform_over_the_disc():
    u = mc.Uncertainty.from_dict({"wind": {"disc": {"radius": 2.0}}})
    s = mc.draw_samples(u, P, np.zeros(12), seed=3, start=0, stop=20000)
    r = np.hypot(s.wind[:, 0], s.wind[:, 1])
    assert r.max() <= 2.0 and np.all(s.wind[:, 2] == 0)
    assert np.mean(r < 1.0) == pytest.approx(0.25, abs=0.01)  # area fraction
    assert abs(np.mean(s.wind[:, 0])) < 0.03


def test_samples_do_not_depend_on_ranges_or_n():
    u = mc.Uncertainty.preset()
    whole = mc.draw_samples(u, P, np.zeros(12), seed=11, start=0, stop=2500)
    cuts = [0, 1, 700, 1024, 1025, 2047, 2500]
    for key in whole.inputs:
        parts = [mc.draw_samples(u, P, np.zeros(12), seed=11, start=a, stop=b).inputs[key]
                 for a, b in zip(cuts[:-1], cuts[1:])]
        assert np.array_equal(np.concatenate(parts), whole.inputs[key])
    other = mc.draw_samples(u, P, np.zeros(12), seed=12, start=0, stop=10)
    assert not np.array_equal(other.inputs["param_m"], whole.inputs["param_m"][:10])


def test_invalid_vehicles_are_redrawn_reproducibly():
    """±40 % on each inertia breaks the triangle inequality often: those draws are redrawn from
    the sample's own stream, so every vehicle is valid and the result is still reproducible."""
    u = mc.Uncertainty.from_dict({"params": {k: {"dist": "uniform", "rel": 0.4} for k in ("Jxx", "Jyy", "Jzz")}})
    s = mc.draw_samples(u, P, np.zeros(12), seed=5, start=0, stop=500)
    assert s.redraws.sum() > 0
    J = np.array([[p.Jxx, p.Jyy, p.Jzz] for p in s.params])
    assert np.all(J[:, 0] + J[:, 1] >= J[:, 2])
    t = mc.draw_samples(u, P, np.zeros(12), seed=5, start=123, stop=130)
    assert np.array_equal(t.inputs["param_Jzz"], s.inputs["param_Jzz"][123:130])
    assert np.array_equal(t.redraws, s.redraws[123:130])


def test_impossible_distribution_is_an_error():
    u = mc.Uncertainty.from_dict({"params": {"m": {"dist": "uniform", "low": -2.0, "high": -1.0}}})
    with pytest.raises(UncertaintyError, match=r"sample 0: 100 draws in a row give no valid vehicle.*'m'"):
        mc.draw_samples(u, P, np.zeros(12), seed=0, start=0, stop=1)


BAD = [
    ("[params]\nm = {dist = 'normal', rel_std = 0.05\n", "not valid TOML"),
    ({"foo": 1}, "unknown key 'foo' = 1"),
    ({"description": 3}, "key 'description' = 3: must be a string"),
    ({"params": 3}, "key 'params' = 3: must be a table"),
    ({"params": {"mass": {"dist": "normal", "std": 0.1}}}, "unknown key 'params.mass'"),
    ({"params": {"m": 0.7}}, "key 'params.m' = 0.7: must be a table"),
    ({"params": {"m": {"std": 0.1}}}, "missing key 'params.m.dist'"),
    ({"params": {"m": {"dist": "gauss", "std": 0.1}}}, "key 'params.m.dist' = 'gauss': unknown distribution"),
    ({"params": {"m": {"dist": 1, "std": 0.1}}}, "key 'params.m.dist' = 1: unknown distribution"),
    ({"params": {"m": {"dist": "normal"}}}, "missing key 'params.m.std' (or 'rel_std')"),
    ({"params": {"m": {"dist": "normal", "std": 0.1, "rel_std": 0.1}}}, "key 'params.m.rel_std' = 0.1: give only one of"),
    ({"params": {"m": {"dist": "normal", "std": -0.1}}}, "key 'params.m.std' = -0.1: must be > 0"),
    ({"params": {"m": {"dist": "normal", "std": "big"}}}, "key 'params.m.std' = 'big': must be a real number"),
    ({"params": {"m": {"dist": "normal", "std": True}}}, "key 'params.m.std' = True: must be a real number"),
    ({"params": {"m": {"dist": "normal", "std": float("nan")}}}, "key 'params.m.std' = nan: must be finite"),
    ({"params": {"m": {"dist": "normal", "std": 0.1, "mean": float("inf")}}}, "key 'params.m.mean' = inf: must be finite"),
    ({"params": {"m": {"dist": "normal", "std": 0.1, "low": 0.5}}}, "key 'params.m.low' = 0.5: unknown key for dist = 'normal'"),
    ({"params": {"m": {"dist": "uniform"}}}, "missing key 'params.m.low' and 'params.m.high'"),
    ({"params": {"m": {"dist": "uniform", "low": 0.6}}}, "missing key 'params.m.high'"),
    ({"params": {"m": {"dist": "uniform", "low": 0.8, "high": 0.6}}}, "key 'params.m.high' = 0.6: must be > low = 0.8 (bounds inverted)"),
    ({"params": {"m": {"dist": "uniform", "low": 0.6, "high": 0.8, "rel": 0.1}}}, "key 'params.m.rel' = 0.1: give only one of"),
    ({"params": {"m": {"dist": "uniform", "rel": 0.0}}}, "key 'params.m.rel' = 0.0: must be > 0"),
    ({"params": {"m": {"dist": "lognormal"}}}, "missing key 'params.m.sigma'"),
    ({"params": {"m": {"dist": "lognormal", "sigma": 0.1, "median": -1.0}}}, "key 'params.m.median' = -1.0: must be > 0"),
    ({"params": {"m": {"dist": "normal", "std": 0.1, "bounds": [0.8, 0.6]}}},
     "key 'params.m.bounds' = [0.8, 0.6]: must be [low, high] with low < high (bounds inverted)"),
    ({"params": {"m": {"dist": "normal", "std": 0.1, "bounds": [0.6]}}}, "key 'params.m.bounds' = [0.6]: must be [low, high]"),
    ({"params": {"m": {"dist": "normal", "std": 0.1, "bounds": [0.6, float("nan")]}}}, "key 'params.m.bounds' = nan: must be finite"),
    ({"params": {"m": {"dist": "normal", "mean": 0.68, "std": 0.01, "bounds": [5.0, 6.0]}}},
     "key 'params.m' = {dist = 'normal', mean = 0.68, std = 0.01, bounds = [5.0, 6.0]}: bounds [5.0, 6.0] hold no probability"),
    ({"params": {"m": {"dist": "uniform", "low": 0.6, "high": 0.7, "bounds": [0.8, 0.9]}}}, "key 'params.m' = "),
    ({"params": {"m": {"dist": "normal", "std": 0.1, "bounds": [0.6, 0.7], "rel_bounds": [-0.1, 0.1]}}},
     "key 'params.m.rel_bounds' = [-0.1, 0.1]: give either 'bounds' or 'rel_bounds'"),
    ({"initial": {"roll": {"dist": "normal", "std": 0.1}}}, "unknown key 'initial.roll'"),
    ({"initial": {"xE_deg": {"dist": "normal", "std": 0.1}}}, "unknown key 'initial.xE_deg'"),
    ({"initial": {"phi": {"dist": "normal", "std": 0.1}, "phi_deg": {"dist": "normal", "std": 1.0}}},
     "key 'initial.phi_deg' = {dist = 'normal', std = 1.0}: state 'phi' is given twice"),
    ({"initial": {"xE": {"dist": "normal", "rel_std": 0.1}}}, "key 'initial.xE.rel_std' = 0.1: unknown key for dist = 'normal'"),
    ({"initial": {"xE": {"dist": "lognormal", "sigma": 0.1}}}, "key 'initial.xE.dist' = 'lognormal': a log-normal"),
    ({"initial": {"xE": {"dist": "uniform", "half_width": -0.2}}}, "key 'initial.xE.half_width' = -0.2: must be > 0"),
    ({"wind": {"w": {"dist": "normal", "std": 1.0}}}, "unknown key 'wind.w'"),
    ({"wind": {"disc": 2.0}}, "key 'wind.disc' = 2.0: must be a table"),
    ({"wind": {"disc": {}}}, "missing key 'wind.disc.radius'"),
    ({"wind": {"disc": {"radius": 2.0, "height": 1.0}}}, "unknown key 'wind.disc.height'"),
    ({"wind": {"disc": {"radius": 0.0}}}, "key 'wind.disc.radius' = 0.0: must be > 0"),
    ({"wind": {"disc": {"radius": 2.0}, "x": {"dist": "normal", "std": 1.0}}},
     "key 'wind.x' = {dist = 'normal', std = 1.0}: give either 'wind.disc' or per-axis"),
]


@pytest.mark.parametrize("data, message", BAD)
def test_bad_files_name_file_key_and_value(tmp_path, data, message):
    path = write(tmp_path, data)
    with pytest.raises(UncertaintyError) as err:
        mc.load_uncertainty(path)
    text = str(err.value)
    assert text.startswith(f"{path}: ") and message in text, text
    assert "\n" not in text
    assert isinstance(err.value, tq.TiltquadError) and isinstance(err.value, ValueError)


def test_relative_forms_are_checked_against_the_nominal_vehicle(tmp_path):
    # JM = 0 has no relative spread: named when the vehicle is known, before anything flies
    path = write(tmp_path, {"params": {"JM": {"dist": "normal", "rel_std": 0.1}}})
    with pytest.raises(UncertaintyError, match=r"u.toml: key 'params.JM' = .*std = 0.0 must be > 0"):
        mc.montecarlo("hover-recovery", n=2, uncertainty=path, params=P.replace(JM=0.0), engine="loop")


def test_missing_file():
    with pytest.raises(UncertaintyError, match="nope.toml: cannot read uncertainty file"):
        mc.load_uncertainty("nope.toml")


# ============================================================================ campaigns
try:
    import tiltquad.sim.batch  # noqa: F401
    ENGINES = ["loop", "batch"]
except ImportError:  # pragma: no cover - until the batch simulator lands
    ENGINES = ["loop"]


@pytest.fixture(scope="module")
def reference_table():
    """A 24-flight campaign in one chunk, in this process: the table every other way must give."""
    return mc.montecarlo("hover-recovery", n=24, chunk_size=24, engine="loop", **FAST).table


@pytest.fixture(scope="module")
def reference_tables(reference_table):
    """The same per engine."""
    out = {"loop": reference_table}
    for e in ENGINES[1:]:
        out[e] = mc.montecarlo("hover-recovery", n=24, chunk_size=24, engine=e, **FAST).table
    return out


def test_table_layout(reference_table):
    t = reference_table
    u = mc.Uncertainty.preset()
    assert t.column_names == ["sample", *u.columns(), "redraws", "status", "event_time_s", *mc.METRIC_NAMES, "success"]
    assert t.column("sample").to_pylist() == list(range(24))
    assert set(t.column("status").to_pylist()) == {"completed"}
    # the loop engine is scenarios.metrics itself: sample 3 flown by hand gives the same row
    row = {c: t.column(c)[3].as_py() for c in t.column_names}
    spec = tq.sim.scenarios.scenario("hover-recovery", P)
    ctrl = tq.sim.scenarios.make_controller("lqr", P, dt=2e-3)
    s = mc.draw_samples(u, P, spec.x0, seed=7, start=3, stop=4)
    traj = tq.simulate(s.params[0], ctrl, x0=spec.x0 + s.dx0[0], t_final=0.2, dt=1e-3, controller_dt=2e-3,
                       reference=spec.reference, wind=tuple(s.wind[0]))
    m = tq.sim.scenarios.metrics(traj, spec, s.params[0])
    assert row["final_position_error_m"] == m["final_position_error_m"]
    assert row["control_effort_Ns"] == m["control_effort_Ns"]
    assert row["param_m"] == s.params[0].m


@pytest.mark.parametrize("engine", ENGINES)
def test_same_table_for_any_chunking_and_two_workers(reference_tables, engine):
    ref = reference_tables[engine]
    many = mc.montecarlo("hover-recovery", n=24, chunk_size=5, engine=engine, **FAST)
    assert many.chunks_computed == 5 and same_table(many.table, ref)
    two = mc.montecarlo("hover-recovery", n=24, chunk_size=7, workers=2, engine=engine, **FAST)
    assert same_table(two.table, ref)
    # a longer campaign starts with the same samples
    longer = mc.montecarlo("hover-recovery", n=30, chunk_size=30, engine=engine, **FAST)
    assert same_table(longer.table.slice(0, 24), ref)


@pytest.mark.parametrize("engine", ENGINES)
def test_dask_local_cluster_gives_the_same_table(reference_tables, engine):
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=1, processes=False, threads_per_worker=2, dashboard_address="127.0.0.1:0") as cluster:
        res = mc.montecarlo("hover-recovery", n=24, chunk_size=6, scheduler=cluster.scheduler_address,
                            engine=engine, **FAST)
        with distributed.Client(cluster) as client:
            res2 = mc.montecarlo("hover-recovery", n=24, chunk_size=10, scheduler=client, engine=engine, **FAST)
    assert same_table(res.table, reference_tables[engine]) and same_table(res2.table, reference_tables[engine])


def test_engine_is_part_of_the_run(tmp_path):
    out = tmp_path / "run"
    res = mc.montecarlo("hover-recovery", n=4, out_dir=out, **FAST)
    assert res.run["engine"] == ENGINES[-1] and res.run["chunk_size"] == (8192 if ENGINES[-1] == "batch" else 16)
    if len(ENGINES) > 1:
        with pytest.raises(MonteCarloError, match="engine: manifest batch, this run loop"):
            mc.montecarlo("hover-recovery", n=4, out_dir=out, resume=True, engine="loop", chunk_size=8192, **FAST)


def test_outputs_written(tmp_path, reference_table):
    out = tmp_path / "run"
    res = mc.montecarlo("hover-recovery", n=24, chunk_size=10, out_dir=out, engine="loop", csv=True,
                        **{**FAST, "plots": True})
    assert same_table(res.table, reference_table)
    names = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()}
    assert names == {".lock", "tiltquad-run.json", "manifest.json", "results.parquet", "results.csv", "summary.json",
                     "chunks/chunk-000000.parquet", "chunks/chunk-000001.parquet", "chunks/chunk-000002.parquet",
                     "plots/final_error_hist.png", "plots/error_vs_m.png", "plots/error_vs_wind_speed.png",
                     next(n for n in names if n.startswith("plots/error_vs_dx0_") or n.startswith("plots/error_vs_J")
                          or n.startswith("plots/error_vs_k") or n.startswith("plots/error_vs_b"))}
    import pyarrow.parquet as pq

    assert same_table(pq.read_table(out / "results.parquet"), reference_table)
    man = json.loads((out / "manifest.json").read_text())
    run = man["run"]
    assert (run["scenario"], run["n"], run["seed"], run["chunk_size"], run["engine"]) == ("hover-recovery", 24, 7, 10, "loop")
    assert run["uncertainty_sha256"] == mc.Uncertainty.preset().sha256()
    assert run["tiltquad_version"] == tq.__version__
    assert [(e["start"], e["stop"], e["rows"]) for e in man["chunks"].values()] == [(0, 10, 10), (10, 20, 10), (20, 24, 4)]
    import hashlib

    for e in man["chunks"].values():
        assert hashlib.sha256((out / e["file"]).read_bytes()).hexdigest() == e["sha256"]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n"] == 24 and summary["success"]["tol_m"] == 0.05
    lines = (out / "results.csv").read_text().splitlines()
    assert lines[0].split(",") == reference_table.column_names and len(lines) == 25
    first = dict(zip(lines[0].split(","), lines[1].split(",")))
    assert float(first["param_m"]) == reference_table.column("param_m")[0].as_py()  # exact round trip
    assert not list(out.rglob("*.tmp"))


def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, reference_table):
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", stop_after=2, **FAST)
    man = json.loads((out / "manifest.json").read_text())
    assert sorted(man["chunks"]) == ["0", "1"] and not (out / "results.parquet").exists()
    with pytest.raises(MonteCarloError, match="already holds a Monte Carlo run.*--resume"):
        mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", **FAST)
    res = mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", resume=True, **FAST)
    assert (res.chunks_reused, res.chunks_computed) == (2, 3)
    assert same_table(res.table, reference_table)
    # resuming a complete run flies nothing and gives the same table again
    again = mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", resume=True, **FAST)
    assert (again.chunks_reused, again.chunks_computed) == (5, 0) and same_table(again.table, reference_table)


def test_interrupted_worker_pool_then_resumed(tmp_path, reference_table):
    """The interruption lands while worker processes are busy: they are stopped, the chunks
    already written stay, and the resumed table is the uninterrupted one."""
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        mc.montecarlo("hover-recovery", n=24, chunk_size=3, out_dir=out, engine="loop", workers=2, stop_after=1, **FAST)
    saved = len(json.loads((out / "manifest.json").read_text())["chunks"])
    assert 1 <= saved < 8
    res = mc.montecarlo("hover-recovery", n=24, chunk_size=3, out_dir=out, engine="loop", resume=True, **FAST)
    assert res.chunks_reused == saved and same_table(res.table, reference_table)


def test_chunk_written_but_not_listed_is_adopted(tmp_path, reference_table):
    """A kill between the chunk's rename and the manifest's: the chunk on disk is checked and kept."""
    out = tmp_path / "run"
    mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", **FAST)
    man = json.loads((out / "manifest.json").read_text())
    del man["chunks"]["3"]
    (out / "manifest.json").write_text(json.dumps(man))
    (out / "chunks" / ".chunk-000004.parquet.abc.tmp").write_bytes(b"half")  # an interrupted atomic write
    res = mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", resume=True, **FAST)
    assert (res.chunks_reused, res.chunks_computed) == (5, 0)
    assert same_table(res.table, reference_table) and not list(out.rglob("*.tmp"))


def test_corrupt_chunk_is_recomputed_with_a_warning(tmp_path, reference_table):
    out = tmp_path / "run"
    mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", **FAST)
    path = out / "chunks" / "chunk-000002.parquet"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    (out / "chunks" / "chunk-000003.parquet").write_bytes(b"not parquet at all")
    with pytest.warns(MonteCarloWarning) as record:
        res = mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=out, engine="loop", resume=True, **FAST)
    text = " ".join(str(w.message) for w in record)
    assert "chunk-000002.parquet" in text and "chunk-000003.parquet" in text and "recomputing" in text
    assert (res.chunks_reused, res.chunks_computed) == (3, 2)
    assert res.summary["timing"]["chunks_recomputed"] == [2, 3]
    assert same_table(res.table, reference_table)


def test_foreign_chunks_and_manifests_are_refused(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=a, engine="loop", **FAST)
    mc.montecarlo("hover-recovery", n=24, chunk_size=5, out_dir=b, engine="loop", **{**FAST, "seed": 8})
    kw = dict(n=24, chunk_size=5, engine="loop", resume=True, **FAST)

    # another run's manifest (different seed): refused, names the difference
    with pytest.raises(MonteCarloError, match=r"manifest.json: belongs to another run \(seed: manifest 8, this run 7\)"):
        mc.montecarlo("hover-recovery", out_dir=b, **kw)
    with pytest.raises(MonteCarloError, match="chunk_size: manifest 5, this run 6"):
        mc.montecarlo("hover-recovery", out_dir=a, **{**kw, "chunk_size": 6})
    # a campaign of an earlier results revision (other metric definitions): never mixed in
    old = tmp_path / "old"
    shutil.copytree(a, old)
    doc = json.loads((old / "manifest.json").read_text())
    doc["run"]["results_revision"] = 1
    (old / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(MonteCarloError, match=r"belongs to another run \(results_revision: manifest 1, this run 2\)"):
        mc.montecarlo("hover-recovery", out_dir=old, **kw)

    # another run's chunk under a listed name: refused, not "repaired"
    c = tmp_path / "c"
    shutil.copytree(a, c)
    shutil.copy(b / "chunks" / "chunk-000001.parquet", c / "chunks" / "chunk-000001.parquet")
    with pytest.raises(MonteCarloError, match=r"chunk-000001.parquet: foreign: written by another run"):
        mc.montecarlo("hover-recovery", out_dir=c, **kw)
    assert (c / "chunks" / "chunk-000001.parquet").read_bytes() == (b / "chunks" / "chunk-000001.parquet").read_bytes()

    # an unlisted chunk of another run
    d = tmp_path / "d"
    shutil.copytree(a, d)
    man = json.loads((d / "manifest.json").read_text())
    del man["chunks"]["4"]
    (d / "manifest.json").write_text(json.dumps(man))
    shutil.copy(b / "chunks" / "chunk-000004.parquet", d / "chunks" / "chunk-000004.parquet")
    with pytest.raises(MonteCarloError, match=r"chunk-000004.parquet: a foreign chunk"):
        mc.montecarlo("hover-recovery", out_dir=d, **kw)

    # our own chunk under the wrong name (wrong sample indices)
    e = tmp_path / "e"
    shutil.copytree(a, e)
    man = json.loads((e / "manifest.json").read_text())
    del man["chunks"]["4"]
    (e / "manifest.json").write_text(json.dumps(man))
    shutil.copy(e / "chunks" / "chunk-000001.parquet", e / "chunks" / "chunk-000004.parquet")
    with pytest.raises(MonteCarloError, match=r"chunk-000004.parquet: a foreign chunk"):
        mc.montecarlo("hover-recovery", out_dir=e, **kw)

    # a chunk file with no manifest, without resume
    f = tmp_path / "f"
    (f / "chunks").mkdir(parents=True)
    shutil.copy(a / "chunks" / "chunk-000000.parquet", f / "chunks")
    with pytest.raises(MonteCarloError, match="a chunk file without a manifest"):
        mc.montecarlo("hover-recovery", out_dir=f, **{**kw, "resume": False})
    # an unreadable manifest
    (f / "manifest.json").write_text("{")
    with pytest.raises(MonteCarloError, match="unreadable manifest"):
        mc.montecarlo("hover-recovery", out_dir=f, **kw)


def test_a_folder_in_use_is_refused(tmp_path):
    fcntl = pytest.importorskip("fcntl")
    out = tmp_path / "run"
    mc.montecarlo("hover-recovery", n=4, chunk_size=2, out_dir=out, engine="loop", **FAST)
    with open(out / ".lock", "a") as fh:  # another run holds the folder
        fcntl.flock(fh, fcntl.LOCK_EX)
        with pytest.raises(MonteCarloError, match="another process is running this Monte Carlo folder"):
            mc.montecarlo("hover-recovery", n=4, chunk_size=2, out_dir=out, engine="loop", resume=True, **FAST)
    res = mc.montecarlo("hover-recovery", n=4, chunk_size=2, out_dir=out, engine="loop", resume=True, **FAST)
    assert res.chunks_reused == 2


def test_killed_process_resumes_to_the_same_table(tmp_path):
    """A real SIGKILL of `tiltquad montecarlo` mid-run, then --resume."""
    out = tmp_path / "killed"
    args = [sys.executable, "-c", "import sys; from tiltquad.cli import montecarlo_command as c; "
            "c.main(sys.argv[1:], standalone_mode=True)",
            "hover-recovery", "--n", "48", "--chunk-size", "4", "--seed", "3", "--t-final", "0.5",
            "--engine", "loop", "--no-plots", "-o", str(out)]
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    listed = 0
    try:
        while time.monotonic() < deadline and proc.poll() is None:
            try:
                listed = len(json.loads((out / "manifest.json").read_text())["chunks"])
            except (OSError, ValueError, KeyError):
                listed = 0
            if listed >= 2:
                break
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert 2 <= listed < 12, "the run finished before it could be killed"
    resumed = mc.montecarlo("hover-recovery", n=48, chunk_size=4, seed=3, t_final=0.5, engine="loop",
                            uncertainty=None, out_dir=out, resume=True, plots=False)
    assert resumed.chunks_reused >= 2 and resumed.chunks_computed >= 1
    whole = mc.montecarlo("hover-recovery", n=48, chunk_size=48, seed=3, t_final=0.5, engine="loop",
                          uncertainty=None, plots=False)
    assert same_table(resumed.table, whole.table)


@pytest.mark.parametrize("scenario", ["translate-level", "gust"])
def test_batch_engine_matches_loop_engine(scenario):
    """The two engines fly the same flights (moves, hold windows, a gust on top of the sampled
    wind): every column agrees to rounding."""
    pytest.importorskip("tiltquad.sim.batch")
    kw = {**FAST, "t_final": 1.5, "controller": "lqi", "n": 6}
    loop = mc.montecarlo(scenario, engine="loop", chunk_size=3, **kw)
    batch = mc.montecarlo(scenario, engine="batch", chunk_size=4, **kw)
    assert loop.table.column_names == batch.table.column_names
    for c in loop.table.column_names:
        x, y = loop.column(c), batch.column(c)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12, err_msg=c)
        else:
            assert np.array_equal(x, y), c


def test_stopped_flights_agree_between_engines():
    """Steep initial pitch with pitch-rate kicks: some flights reach the Euler singularity and stop;
    status, event time and the metrics of the stopped flights agree between the engines."""
    pytest.importorskip("tiltquad.sim.batch")
    u = {"params": {"kp": {"dist": "uniform", "rel": 0.5}},
         "initial": {"theta_deg": {"dist": "uniform", "low": 40.0, "high": 75.0},
                     "q": {"dist": "uniform", "half_width": 3.0}}}
    kw = dict(n=16, uncertainty=u, seed=2, plots=False, t_final=0.5)
    loop = mc.montecarlo("hover-recovery", engine="loop", **kw)
    batch = mc.montecarlo("hover-recovery", engine="batch", chunk_size=5, **kw)
    status = loop.column("status")
    assert "singular" in set(status) and "completed" in set(status)
    assert np.array_equal(status, batch.column("status"))
    for c in loop.table.column_names:
        x, y = loop.column(c), batch.column(c)
        if x.dtype.kind == "f":
            np.testing.assert_allclose(y, x, rtol=1e-12, atol=1e-12, err_msg=c)
    stopped = status != "completed"
    assert np.all(np.isfinite(loop.column("event_time_s")[stopped]))
    assert np.all(np.isnan(loop.column("event_time_s")[~stopped]))
    # the worst samples list the stopped flights first
    k = int(stopped.sum())
    assert {w["sample"] for w in loop.summary["worst"][:k]} == set(np.nonzero(stopped)[0].tolist())


def test_progress_line_on_a_terminal():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    stream = Tty()
    bar = Progress(1000, initial=200, unit="flights", stream=stream, delay=0.0, interval=0.0)
    time.sleep(0.02)
    bar.update(600)
    text = stream.getvalue()
    assert "600/1000 flights" in text and "flights/s" in text and "ETA" in text and " 60%" in text
    bar.close()
    assert stream.getvalue().endswith("\r")
    quiet = io.StringIO()  # not a terminal: nothing
    Progress(10, unit="flights", stream=quiet, delay=0.0, interval=0.0).update(5)
    assert quiet.getvalue() == ""


def test_option_errors():
    with pytest.raises(tq.InputError, match="unknown scenario 'hover'"):
        mc.montecarlo("hover", n=2, uncertainty=None)
    with pytest.raises(tq.InputError, match="n = 0: must be an integer >= 1"):
        mc.montecarlo("gust", n=0, uncertainty=None)
    with pytest.raises(tq.InputError, match="seed = -1"):
        mc.montecarlo("gust", n=2, uncertainty=None, seed=-1)
    with pytest.raises(tq.InputError, match="either workers .* or scheduler"):
        mc.montecarlo("gust", n=2, uncertainty=None, workers=2, scheduler="tcp://127.0.0.1:1")
    with pytest.raises(tq.InputError, match="resume needs out_dir"):
        mc.montecarlo("gust", n=2, uncertainty=None, resume=True)
    with pytest.raises(tq.InputError, match="engine 'batch' flies the LQR family only"):
        mc.montecarlo("gust", n=2, uncertainty=None, controller="allocation", engine="batch")
    with pytest.raises(tq.InputError, match="t_final = 0.2005 s is not an integer multiple of dt"):
        mc.montecarlo("gust", n=2, uncertainty=None, t_final=0.2005, engine="loop")
    with pytest.raises(tq.InputError, match="unknown engine 'gpu'"):
        mc.montecarlo("gust", n=2, uncertainty=None, engine="gpu")


# ============================================================================ statistics
def test_wilson_interval_formula():
    z = 1.959963984540054
    for k, n in [(0, 10), (3, 10), (10, 10), (81, 263), (9990, 10000)]:
        lo, hi = mc.wilson_interval(k, n)
        # the Wilson bounds solve |p_hat - p| = z sqrt(p (1 - p) / n) for p
        p = k / n
        a, b, c = 1 + z * z / n, -(2 * p + z * z / n), p * p
        roots = sorted(np.roots([a, b, c]).real)
        assert (lo, hi) == pytest.approx(roots, abs=1e-12)
        assert lo <= p <= hi
    assert mc.wilson_interval(0, 10)[0] == 0.0 and mc.wilson_interval(0, 10)[1] == pytest.approx(z * z / (10 + z * z))
    assert mc.wilson_interval(81, 263) == pytest.approx((0.2553, 0.3662), abs=1e-4)  # the textbook example
    assert mc.wilson_interval(0, 0) == (0.0, 1.0)


def test_summary_of_a_known_table():
    n = 20
    err = np.linspace(0.0, 0.19, n)  # 0.00, 0.01, ..., 0.19
    status = np.array(["completed"] * n, dtype=object)
    status[[2, 7]] = "diverged"
    err[7] = np.nan
    table = {"sample": np.arange(n), "param_m": np.linspace(0.6, 0.8, n), "redraws": np.zeros(n, int),
             "status": status, "event_time_s": np.where(status == "diverged", 1.5, np.nan),
             "final_position_error_m": err, "settling_time_s": np.full(n, np.nan), "overshoot_m": np.arange(n) * 1.0}
    s = mc.summarize(table, scenario="hover-recovery", success_tol=0.05, n_worst=4)
    # successes: completed and err < 0.05: samples 0, 1, 3, 4 (2 diverged)
    assert s["success"]["k"] == 4 and s["success"]["rate"] == 4 / 20
    assert s["success"]["ci95"] == pytest.approx(list(mc.wilson_interval(4, 20)))
    assert s["status"] == {"completed": 18, "diverged": 2}
    fin = err[np.isfinite(err)]
    assert s["percentiles"]["final_position_error_m"]["p50"] == pytest.approx(np.percentile(fin, 50))
    assert s["percentiles"]["final_position_error_m"]["n_finite"] == 19
    # 0 .. 19: linear interpolation between order statistics, p5 at rank 0.95
    assert s["percentiles"]["overshoot_m"] == pytest.approx({"p5": 0.95, "p50": 9.5, "p95": 18.05, "mean": 9.5,
                                                             "min": 0.0, "max": 19.0, "n_finite": 20}, rel=1e-14)
    assert s["percentiles"]["settling_time_s"]["p50"] is None
    assert s["inputs"]["param_m"]["min"] == 0.6
    # worst: the flights that did not complete first (NaN error worst), then the largest errors
    assert [w["sample"] for w in s["worst"]] == [7, 2, 19, 18]
    assert s["worst"][0]["final_position_error_m"] is None and s["worst"][0]["param_m"] == pytest.approx(0.6 + 7 * 0.2 / 19)
    json.dumps(s, allow_nan=False)
    # the default tolerance is the scenario's
    assert mc.summarize(table, scenario="square")["success"]["tol_m"] == 0.25


# ============================================================================ command line


def test_cli_json_and_table(capsys, tmp_path):
    base = ["montecarlo", "hover-recovery", "--n", "6", "--seed", "7", "--t-final", "0.2", "--engine", "loop",
            "--no-plots", "--controller", "lqi"]
    code, out, err = run_cli(capsys, *base, "-o", str(tmp_path / "a"), "--format", "json", "--csv")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["summary"]["n"] == 6 and doc["summary"]["run"]["controller"] == "lqi"
    assert (tmp_path / "a" / "results.csv").is_file() and "wrote" in err
    code, out, err = run_cli(capsys, *base, "-o", str(tmp_path / "a"), "--resume")
    assert code == 0, err
    assert "success:" in out and "Wilson" in out and "worst samples:" in out and "final_position_error_m" in out


@pytest.mark.parametrize("args, fragment", [
    (["montecarlo", "hover", "--n", "2"], "unknown scenario 'hover'"),
    (["montecarlo", "gust", "--n", "0"], "Invalid value for '--n': 0 is not in the range"),
    (["montecarlo", "gust", "--n", "2", "--uncertainty", "missing.toml"], "missing.toml: cannot read uncertainty file"),
    (["montecarlo", "gust", "--n", "2", "--engine", "loop", "--t-final", "0.0005"], "t_final"),
    (["montecarlo", "gust"], "Missing option '--n'"),
])
def test_cli_errors_one_line(capsys, tmp_path, args, fragment):
    code, out, err = run_cli(capsys, *args, "-o", str(tmp_path / "x"))
    assert code == 2 and fragment in err and err.count("\n") == 1, err


def test_cli_bad_uncertainty_file(capsys, tmp_path):
    path = write(tmp_path, {"params": {"m": {"dist": "normal", "std": -1.0}}})
    code, out, err = run_cli(capsys, "montecarlo", "gust", "--n", "2", "--uncertainty", str(path), "-o", str(tmp_path / "x"))
    assert code == 2 and f"{path}: key 'params.m.std' = -1.0: must be > 0" in err and err.count("\n") == 1
