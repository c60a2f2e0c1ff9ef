"""The report treats a result folder as hostile input (issue 9, findings 1, 7 and 11).

* Names and text from the folder's JSON files reach the page escaped, never as markup, and the
  page's Content-Security-Policy lets only its own two scripts run (the browser half of this is in
  ``test_report_browser.py``).
* Malformed files (ragged matrices, wrong types, invalid JSON, non-UTF-8, oversized) give one
  :class:`~tiltquad.errors.InputError` line naming the file and the key; the CLI exits 2.
* A file of the folder that is a symbolic link or not a regular file is refused, not followed.
* Seeded fuzzing of the JSON files gives a report or one InputError line, nothing else
  (``TQ_FUZZ=N`` and ``TQ_FUZZ_SEED=S`` run longer or other trials).
"""

from __future__ import annotations

import copy
import json
import os
import re
import shutil
from pathlib import Path

import pytest

from tiltquad.errors import InputError

pytest.importorskip("plotly", reason="the report needs plotly (the 'report' extra)")
pytest.importorskip("jinja2", reason="the report needs jinja2 (the 'report' extra)")
pytest.importorskip("latex2mathml", reason="the report needs latex2mathml (the 'report' extra)")

from test_report import figures_of, make_flight  # noqa: E402
from tiltquad.report import _load, build_report, labels, load_folder  # noqa: E402

SCRIPT = "</script><script>alert(1)</script>"
IMG = "<img src=x onerror=alert(1)>"
LINK = '<a href="javascript:alert(1)">x</a>'
EVIL = (SCRIPT, IMG, LINK)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    return make_flight(tmp_path_factory.mktemp("sec") / "sideways")


def _edit(path: Path, fn) -> None:
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def make_evil_flight(src: Path, dst: Path) -> Path:
    """A copy of a flight folder whose state and input names (in linear.json, analysis.json and
    lqr.json) and summary texts carry markup."""
    shutil.copytree(src, dst)
    rename = {"u": SCRIPT, "v": IMG, "w": LINK, "alpha1": IMG, "alpha2": SCRIPT}

    def names(lst):
        return [rename.get(n, n) for n in lst]

    def linear(d):
        d["state_names"], d["input_names"] = names(d["state_names"]), names(d["input_names"])
        d["output_names"] = names(d["output_names"])
        d["metadata"][IMG] = SCRIPT

    def analysis(d):
        d["state_names"] = names(d["state_names"])
        d["controllability"] = {IMG: dict(c, inputs=names(c["inputs"]), group=SCRIPT,
                                          uncontrollable_states={IMG: 1.0, SCRIPT: 0.5})
                                for c in d["controllability"].values()}
        if d.get("observability"):
            d["observability"]["outputs"] = names(d["observability"]["outputs"])

    def lqr(d):
        d["state_names"], d["input_names"] = names(d["state_names"]), names(d["input_names"])
        d["convention"], d["integral"] = SCRIPT, [IMG]

    def summary(d):
        d.update(scenario=IMG, description=SCRIPT, controller=LINK, status=SCRIPT, message=IMG,
                 events=[{"time": 0.5, "kind": IMG, "message": SCRIPT}])
        d["metrics"] = {IMG: 1.0, "m": SCRIPT}
        d[SCRIPT] = {IMG: [LINK]}

    for name, fn in (("linear.json", linear), ("analysis.json", analysis), ("lqr.json", lqr),
                     ("summary.json", summary)):
        _edit(dst / name, fn)
    return dst


def make_montecarlo(dst: Path, text: str = "hover-recovery") -> Path:
    """A small, hand-written Monte Carlo folder (manifest and summary, no results table) whose
    names and texts are ``text``."""
    dst.mkdir(parents=True)
    run = {"format": "tiltquad.MonteCarlo/1", "scenario": text, "controller": text, "n": 4, "seed": 1,
           "engine": text, "uncertainty": {"description": text, text: [text]}}
    (dst / "manifest.json").write_text(json.dumps({"format": "tiltquad.MonteCarlo/1", "run": run,
                                                   "uncertainty_file": text, "chunks": {}}))
    stats = {"p5": 0.1, "p50": 0.2, "p95": 0.3, "mean": 0.2, "min": 0.1, "max": 0.4, "n_finite": 4}
    summary = {"scenario": text, "n": 4, "status": {"completed": 3, text: 1},
               "success": {"criterion": text, "tol_m": 0.05, "k": 3, "rate": 0.75, "ci95": [0.3, 0.95],
                           "ci_method": text},
               "percentiles": {"final_position_error_m": stats, text: stats}, "inputs": {text: stats},
               "redraws": 0, "worst": [{"sample": 2, "status": text, "final_position_error_m": 0.3, text: text}],
               "run": run, "timing": {"elapsed_s": 0.5}}
    (dst / "summary.json").write_text(json.dumps(summary))
    return dst


@pytest.fixture(scope="module")
def evil_report(flight, tmp_path_factory):
    base = tmp_path_factory.mktemp("evil")
    dirs = [make_evil_flight(flight, base / "flight"), make_montecarlo(base / "mc", text=IMG)]
    return build_report(dirs, out=base / "out")


# ---------------------------------------------------------------------------------- finding 1: XSS
def test_labels_mark_up_only_tiltquad_names():
    assert labels.html("Omega1_cmd") == "Ω<sub>1</sub> (cmd)" and labels.html("xE") == "x<sub>E</sub>"
    assert labels.html("int_zE") == "∫z<sub>E</sub>" and labels.html("phi_ref") == "φ (ref)"
    assert labels.html(IMG) == "&lt;img src=x onerror=alert(1)&gt;"
    assert labels.html("Omega1<b>") == "Omega1&lt;b&gt;" and labels.html("xE_<i>") == "xE_&lt;i&gt;"
    assert labels.tex("$\\alpha$") == "\\$\\alpha\\$" and labels.tex("alpha3") == "$\\alpha_{3}$"


def test_names_and_texts_from_files_reach_the_page_escaped(evil_report):
    text = evil_report.read_text("utf-8")
    for s in EVIL:
        assert s not in text, s  # not in the markup, not in the embedded JSON either
    assert "<img" not in text and '<a href="javascript' not in text
    assert text.count("<script") == text.count("</script>")
    # Every piece shows up as text: in the tables (HTML-escaped) ...
    assert "&lt;img src=x onerror=alert(1)&gt;" in text
    assert "&lt;/script&gt;&lt;script&gt;alert(1)&lt;/script&gt;" in text
    # ... and in the plotly figures (compressed payload, escaped HTML inside, which plotly shows as
    # the literal text).
    figs = list(figures_of(text).values())
    gains = next(f for f in figs if f["data"] and f["data"][0].get("type") == "heatmap")
    assert "&lt;img src=x onerror=alert(1)&gt;" in gains["data"][0]["x"]
    # The only script is the page's own, plus JSON and octet-stream data blocks (plotly.js among them).
    assert len(re.findall(r"<script>", text)) == 1
    assert all(t in ('type="application/json"', 'type="application/octet-stream"')
               for t in re.findall(r"<script ([^>]*?)\s*id=", text))


def test_csv_units_reach_plot_titles_escaped(flight, tmp_path):
    d = tmp_path / "units"
    shutil.copytree(flight, d)
    lines = (d / "trajectory.csv").read_text().split("\n", 1)
    (d / "trajectory.csv").write_text(lines[0].replace("p [rad/s]", "p [<img src=x onerror=alert(1)>]", 1)
                                      + "\n" + lines[1])
    text = build_report([d], out=tmp_path / "out").read_text()
    assert IMG not in text and "<img" not in text
    states = list(figures_of(text).values())
    titles = [a["text"] for f in states for a in f["layout"].get("annotations", []) if "text" in a]
    assert "p [&lt;img src=x onerror=alert(1)&gt;]" in titles


# ---------------------------------------------------------------------------------- finding 7: bad files
def _ragged_a(d):
    d["A"][3] = d["A"][3][:-1]


def _set(key, value):
    def fn(d):
        d[key] = value
    return fn


CASES = [
    # (file, how it is broken, fragment of the message naming the key)
    ("linear.json", _ragged_a, "linear.json: A[3]: expected a list of 12 finite numbers"),
    ("linear.json", _set("A", [[float("nan")] * 12] * 12), "linear.json: A[0]: expected a list of 12 finite"),
    ("linear.json", _set("x0", [0.0] * 3), "linear.json: x0: expected a list of 12 finite numbers"),
    ("linear.json", _set("state_names", ["p"] * 12), "linear.json: state_names: expected distinct names"),
    ("linear.json", _set("input_names", "Omega1"), "linear.json: input_names: expected a list of at most 64 names"),
    ("analysis.json", _set("controllability", [1, 2]), "analysis.json: controllability: expected a JSON object"),
    ("analysis.json", _set("eigenvalues", ["1+2j"]), "analysis.json: eigenvalues[0]: expected a finite number"),
    ("analysis.json", lambda d: d["controllability"]["all"].update(rank="10"),
     "analysis.json: controllability.all.rank: expected an integer"),
    ("lqr.json", lambda d: d.update(poles=[str(p) for p in d["poles"]]), "lqr.json: poles[0]: expected a finite"),
    ("lqr.json", lambda d: d["K"].append([1.0]), "lqr.json: K: expected a list of 8 rows"),
    ("lqr.json", _set("dt", "fast"), "lqr.json: dt: expected a positive number"),
    ("lqr.json", _set("R", [[1.0]]), "lqr.json: R: expected a list of 8 rows"),
    ("summary.json", _set("events", "none"), "summary.json: events: expected a list"),
    ("summary.json", _set("metrics", {"x": [1, 2]}), "summary.json: metrics.x: expected a string, number"),
    ("summary.json", _set("status", 3), "summary.json: status: expected a string"),
]


BYTE_CASES = [
    ("linear.json", b"[1, 2, 3]", "linear.json: expected a JSON object, got list"),
    ("analysis.json", b"{\"eigenvalues\": [1, 2", "analysis.json: not valid JSON"),
    ("lqr.json", b"\"K\"", "lqr.json: expected a JSON object, got str"),
    ("summary.json", "{\"scenario\": \"caf\xe9\"}".encode("latin-1"), "summary.json: cannot read result file (not UTF-8 text: byte 0xe9 at offset 17)"),
    ("summary.json", b"{\"n\": " + b"9" * 5000 + b"}", "summary.json: not valid JSON"),
    ("summary.json", b"[" * 100_000 + b"]" * 100_000, "summary.json: not valid JSON"),
    ("summary.json", b"{\"a\": " + b"[" * 40 + b"]" * 40 + b"}", "summary.json: nested deeper than 32 levels"),
    ("trajectory.csv", b"t [s],xE [m]\n0,\xff\n", "trajectory.csv: cannot read result file (not UTF-8 text: byte 0xff at offset 15)"),
    ("trajectory.csv", b"t [s],xE [m]\n0,1\x00\n", "trajectory.csv, line 2: a cell is not a number"),
    ("trajectory.csv", b"t [s],xE [m]\n0,\"" + b"1" * 200_000 + b"\"\n", "trajectory.csv, line 2: not a valid CSV"),
    ("trajectory.csv", b"t [s],xE [m]\n0,1\n0.1,x\n", "trajectory.csv, line 3: a cell is not a number"),
]

MC_CASES = [
    ("summary.json", _set("n", "x"), "summary.json: n: expected an integer >= 0, got 'x'"),
    ("summary.json", lambda d: d["status"].update(completed="many"), "summary.json: status.completed: expected an"),
    ("summary.json", lambda d: d["success"].update(ci95=[0.1, 0.2, 0.3]), "summary.json: success.ci95: expected"),
    ("summary.json", lambda d: d["success"].update(rate="high"), "summary.json: success.rate: expected a finite"),
    ("summary.json", _set("worst", {"sample": 1}), "summary.json: worst: expected a list"),
    ("summary.json", lambda d: d["percentiles"]["final_position_error_m"].update(p50="0.2"),
     "summary.json: percentiles.final_position_error_m.p50: expected a number"),
    ("summary.json", lambda d: d["run"].update(uncertainty="wide"), "summary.json: run.uncertainty: expected a JSON"),
    ("manifest.json", lambda d: d["run"].update(n=-1), "manifest.json: run.n: expected an integer >= 0"),
]


def _assert_one_line_error(folder: Path, fragment: str, capsys) -> None:
    from tiltquad.cli import main

    with pytest.raises(InputError) as exc:
        build_report([folder], out=folder.parent / "out")
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) < 400 and str(folder) in msg and fragment in msg, msg
    assert not (folder.parent / "out" / "report.html").exists()
    code = main(["report", "--from", str(folder), "-o", str(folder.parent / "cli-out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and fragment in err and "Traceback" not in err, err


@pytest.mark.parametrize("name, mutate, fragment", CASES, ids=[c[2].split(": expected")[0] for c in CASES])
def test_malformed_flight_file_is_one_line_naming_file_and_key(flight, tmp_path, capsys, name, mutate, fragment):
    d = tmp_path / "bad"
    shutil.copytree(flight, d)
    _edit(d / name, mutate)
    _assert_one_line_error(d, fragment, capsys)


@pytest.mark.parametrize("name, data, fragment", BYTE_CASES, ids=[c[2][:40] for c in BYTE_CASES])
def test_undecodable_or_invalid_file_is_one_line(flight, tmp_path, capsys, name, data, fragment):
    d = tmp_path / "bad"
    shutil.copytree(flight, d)
    (d / name).write_bytes(data)
    _assert_one_line_error(d, fragment, capsys)


@pytest.mark.parametrize("name, mutate, fragment", MC_CASES, ids=[c[2].split(": expected")[0] for c in MC_CASES])
def test_malformed_montecarlo_file_is_one_line(tmp_path, capsys, name, mutate, fragment):
    d = make_montecarlo(tmp_path / "mc")
    build_report([d], out=tmp_path / "ok")  # the hand-written folder itself is valid
    _edit(d / name, mutate)
    _assert_one_line_error(d, fragment, capsys)


def test_oversized_files_are_refused_before_parsing(flight, tmp_path, monkeypatch):
    d = tmp_path / "big"
    shutil.copytree(flight, d)
    size = (d / "summary.json").stat().st_size
    monkeypatch.setattr(_load, "MAX_JSON_BYTES", size - 1)
    with pytest.raises(InputError, match=rf"summary.json: cannot read result file \({size} bytes; the limit is {size - 1}\)"):
        load_folder(d)
    monkeypatch.setattr(_load, "MAX_JSON_BYTES", 16 * 2**20)
    monkeypatch.setattr(_load, "MAX_TABLE_BYTES", 1000)
    with pytest.raises(InputError, match=r"trajectory.csv: cannot read result file \(\d+ bytes; the limit is 1000\)"):
        load_folder(d)
    assert _load.MAX_JSON_BYTES == 16 * 2**20 and _load.MAX_COLUMNS == 4096
    monkeypatch.undo()
    assert _load.MAX_TABLE_BYTES == 256 * 2**20


# ---------------------------------------------------------------------------------- finding 11: links
def test_symbolic_links_in_a_folder_are_refused_not_followed(flight, tmp_path, capsys):
    secret = tmp_path / "secret.json"
    secret.write_text(json.dumps({"scenario": "TOP-SECRET-7f3a", "status": "completed"}))
    d = tmp_path / "linked"
    shutil.copytree(flight, d)
    (d / "summary.json").unlink()
    (d / "summary.json").symlink_to(secret)
    _assert_one_line_error(d, "summary.json: is a symbolic link; only regular files of a result folder are read",
                           capsys)
    assert not any("TOP-SECRET" in p.read_text() for p in tmp_path.rglob("*.html"))
    # A link to a table, and a manifest link that would make the folder look like a campaign.
    (d / "summary.json").unlink()
    shutil.copy(flight / "summary.json", d / "summary.json")
    (d / "linear_vs_nonlinear.csv").unlink()
    (d / "linear_vs_nonlinear.csv").symlink_to(flight / "linear_vs_nonlinear.csv")
    with pytest.raises(InputError, match="linear_vs_nonlinear.csv: is a symbolic link"):
        build_report([d], out=tmp_path / "out")
    (d / "linear_vs_nonlinear.csv").unlink()
    mc = make_montecarlo(tmp_path / "mc")
    (d / "manifest.json").symlink_to(mc / "manifest.json")
    with pytest.raises(InputError, match="manifest.json: is a symbolic link"):
        load_folder(d)
    (d / "manifest.json").unlink()
    # The folder itself may be a link (the user named it): it is read.
    (tmp_path / "alias").symlink_to(d)
    assert load_folder(tmp_path / "alias").name == "sideways"


def test_fifos_and_folders_in_place_of_files_are_refused_without_blocking(flight, tmp_path):
    d = tmp_path / "odd"
    shutil.copytree(flight, d)
    (d / "lqr.json").unlink()
    os.mkfifo(d / "lqr.json")  # reading it would block forever
    with pytest.raises(InputError, match="lqr.json: not a regular file"):
        load_folder(d)
    with pytest.raises(InputError, match=r"lqr.json: cannot read result file \(not a regular file: a FIFO\)"):
        _load.read_regular_file(d / "lqr.json", 100)
    (d / "lqr.json").unlink()
    (d / "analysis.json").unlink()
    (d / "analysis.json").mkdir()
    with pytest.raises(InputError, match="analysis.json: not a regular file"):
        load_folder(d)


# ---------------------------------------------------------------------------------- fuzz
JUNK = ("x", "", -1, 0, 2**70, 1e308, -1e-308, None, True, [], {}, [[1.0, 2.0], [3.0]], ["a", "a"], {"re": 1},
        [1.0, "2"], IMG)


def _paths(v, prefix=()):
    """Every (path, value) in a JSON tree."""
    yield prefix, v
    items = v.items() if isinstance(v, dict) else enumerate(v) if isinstance(v, list) else ()
    for k, c in items:
        yield from _paths(c, prefix + (k,))


def _mutate(d, rng):
    paths = [p for p, _ in _paths(d) if p]
    for _ in range(rng.integers(1, 4)):
        p = paths[rng.integers(len(paths))]
        target = d
        try:
            for k in p[:-1]:
                target = target[k]
            target[p[-1]] = copy.deepcopy(JUNK[rng.integers(len(JUNK))])
        except (KeyError, IndexError, TypeError):  # an earlier mutation replaced a parent
            pass


def test_fuzzed_result_files_give_a_report_or_one_input_error(flight, tmp_path):
    import numpy as np

    from tiltquad.report import render_report

    short = make_flight(tmp_path / "short", t_final=0.3)
    mc = make_montecarlo(tmp_path / "mc")
    rng = np.random.default_rng(int(os.environ.get("TQ_FUZZ_SEED", 20240609)))
    originals = {(folder, name): (folder / name).read_bytes()
                 for folder, names in ((short, ("linear.json", "analysis.json", "lqr.json", "summary.json")),
                                       (mc, ("summary.json", "manifest.json"))) for name in names}
    outcomes = {"report": 0, "error": 0}
    for trial in range(int(os.environ.get("TQ_FUZZ", 60))):
        (folder, name), raw = list(originals.items())[trial % len(originals)]
        if trial % 5 == 4:  # raw byte flips too
            b = bytearray(raw)
            for i in rng.integers(0, len(b), size=3):
                b[i] = int(rng.integers(0, 256))
            data = bytes(b)
        else:
            d = json.loads(raw)
            _mutate(d, rng)
            data = json.dumps(d).encode()
        (folder / name).write_bytes(data)
        try:
            render_report([load_folder(folder)])
            outcomes["report"] += 1
        except InputError as exc:
            assert "\n" not in str(exc) and str(folder) in str(exc), exc
            outcomes["error"] += 1
        finally:
            (folder / name).write_bytes(raw)
    assert outcomes["report"] > 5 and outcomes["error"] > 20, outcomes


def test_static_figures_take_names_as_plain_text(flight, tmp_path):
    from tiltquad.report import build_static

    d = make_evil_flight(flight, tmp_path / "evil")
    _edit(d / "summary.json", lambda s: s.update(scenario="cost $x^{2$ run"))
    _edit(d / "lqr.json", lambda s: s.update(state_names=["$\\frac{$"] + s["state_names"][1:]))
    files = build_static([d], tmp_path / "fig", formats=("svg",))
    gains = next(p for p in files if p.name == "gains.svg").read_text()
    assert "cost $x^{2$ run: gains K" in gains and "$\\frac{$" in gains  # shown as typed, not parsed


def test_text_columns_of_results_parquet_are_never_decoded(tmp_path):
    """A text column decompresses to any size (400 cells of 1 MiB took a 21 kB file to 1.5 GB of
    memory): only numeric and boolean columns are read; a used column of text is refused."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from tiltquad.report import load_folder

    d = make_montecarlo(tmp_path / "mc")
    n = 64
    pq.write_table(pa.table({"blob": pa.array(["a" * (1 << 20)] * n), "sample": pa.array(range(n)),
                             "final_position_error_m": pa.array([0.1] * n), "success": pa.array([True] * n),
                             "status": pa.array(["completed"] * n)}),
                   d / "results.parquet", compression="zstd", use_dictionary=False)
    assert (d / "results.parquet").stat().st_size < 100_000
    mc = load_folder(d)
    assert set(mc.results) == {"sample", "final_position_error_m", "success", "status"}
    assert len(mc.results["sample"]) == n and list(mc.results["status"]) == ["completed"] * n
    pq.write_table(pa.table({"status": pa.array(["x" * 100_000] * n)}), d / "results.parquet",
                   compression="zstd", use_dictionary=False)
    with pytest.raises(InputError, match="column 'status' holds 6400... bytes of text, more than 64 per row"):
        load_folder(d)
    pq.write_table(pa.table({"param_m": pa.array(["1.0"] * n)}), d / "results.parquet")
    with pytest.raises(InputError, match="column 'param_m': expected numbers, got string"):
        load_folder(d)


def test_an_integer_beyond_the_float_range_is_one_line(tmp_path):
    """10**400 in a result file (any number field) raised OverflowError deep in the report."""
    from tiltquad.report import load_folder

    d = make_montecarlo(tmp_path / "mc")
    (d / "summary.json").write_text((d / "summary.json").read_text().replace('"elapsed_s": 0.5', '"elapsed_s": 1' + "0" * 400))
    with pytest.raises(InputError, match="summary.json: not valid JSON .*integer of 401 digits is beyond the float range"):
        load_folder(d)


def test_long_tables_and_names_from_files_are_capped(tmp_path):
    """200k events took 11.5 s and 12.9 MB of page, a 5 MB loop name was pasted whole: each table
    from a file shows its first MAX_TABLE_ROWS rows and says how many more there are; a name or a
    message is cut at MAX_TEXT characters."""
    from tiltquad.report._tables import MAX_TABLE_ROWS, MAX_TEXT

    d = make_flight(tmp_path / "flight", files="summary", t_final=1.0, dt=0.05)
    s = json.loads((d / "summary.json").read_text())
    s["events"] = [{"time": 0.1, "kind": "saturation", "message": f"event {k} " + "x" * 1000} for k in range(1000)]
    s["metrics"] = {f"m{k}": 1.0 for k in range(1000)}
    (d / "summary.json").write_text(json.dumps(s))
    m = make_montecarlo(tmp_path / "mc")
    s = json.loads((m / "summary.json").read_text())
    s["status"] = {f"kind{k}": 1 for k in range(1000)}
    s["worst"] = [{"sample": k, "status": "completed", "final_position_error_m": 0.1,
                   **{f"param_p{j}": 1.0 for j in range(50)}} for k in range(300)]
    (m / "summary.json").write_text(json.dumps(s))
    page = build_report([d, m], out=tmp_path / "rep").read_text()
    assert f"… {1000 - MAX_TABLE_ROWS} more events not shown" in page and "event 199 " in page and "event 200 " not in page
    assert f"… {1000 - MAX_TABLE_ROWS} more metrics not shown" in page and "m199" in page and "m200<" not in page
    assert f"… {1000 - MAX_TABLE_ROWS} more statuses not shown" in page
    assert f"… {300 - MAX_TABLE_ROWS} more worst samples not shown (the first 40 of 53 columns shown)" in page
    assert "x" * (MAX_TEXT + 1) not in page and "x" * (MAX_TEXT - 20) in page
