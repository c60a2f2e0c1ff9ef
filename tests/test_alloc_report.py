"""The report's allocation section (tiltquad.report.allocation_section): the numbers of a comparison
folder reach the template data and the page, hostile folders are refused or escaped."""

from __future__ import annotations

import json
import os

import jinja2
import pytest

from tiltquad.errors import InputError
from tiltquad.report import allocation_section as S
from tiltquad.report.sections import num
from tiltquad.sim import allocation_compare as C


def _rows():
    rows = []
    for s, floor in (("dash", 0.0), ("pitch-step", 10.41)):
        rows.append({"scenario": s, "fidelity": "quasi-static", "allocator": "exact", "actuators": "ideal",
                     "status": "completed", "peak_att_deg": floor})
        for f, k in (("quasi-static", 1.0), ("full", 2.0)):
            for a, att in zip(C.ALLOCATORS, (56.3, 10.5, 138.2, 10.4)):
                rows.append({"scenario": s, "fidelity": f, "allocator": a, "actuators": "realistic",
                             "status": "completed", "peak_pos_m": 0.1 * k, "rms_pos_m": 0.05, "peak_att_deg": k * att,
                             "rms_att_deg": 1.0, "clipped_frac": 0.0, "rate_limited_frac": 0.1, "within_limits": True,
                             "commands_within_limits": True, "tilt_overshoot_mrad": 0.0})
    return rows


def _folder(tmp_path, rows=None, bench=None):
    rows = _rows() if rows is None else rows
    doc = {"format": C.FORMAT, "target_reduction": C.TARGET_REDUCTION, "rows": rows, "targets": C._targets(rows)}
    C.write_comparison(doc, tmp_path)
    if bench is not None:
        (tmp_path / S.BENCH_FILE).write_text(json.dumps(bench), encoding="utf-8")
    return tmp_path


def _env():
    env = jinja2.Environment(loader=jinja2.PackageLoader("tiltquad.report", "templates"),
                             autoescape=jinja2.select_autoescape(["html", "j2"], default_for_string=True, default=True),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["num"] = num
    return env


def test_section_carries_the_comparison_and_renders(tmp_path):
    bench = {"timing": {"cpu_p50_us": 300.0, "cpu_p99_us": 700.0}, "c": {"ns_p50": 5600.0, "ns_p99": 14900.0,
             "y_within_1e-12_frac": 0.994},
             "excess": {"n": 1000, "n_best": 100, "bound_violations": {"wls": 0, "pinv-clip": 0},
                        "wls": {"within_1pct_frac": 1.0, "excess_p50": 0.0, "excess_p90": 0.0, "excess_p99": 1e-9,
                                "excess_max": 2e-9}}}
    folder = _folder(tmp_path, bench=bench)
    assert S.is_allocation_dir(folder)
    figs = []
    d = S.allocation_section(0, S.load_allocation(folder), lambda f: figs.append(f) or f"fig{len(figs)}")
    assert len(d["rows"]) == 18 and d["figures"] == ["fig1"]
    t = {(x["scenario"], x["fidelity"]): x for x in d["targets"]}
    ps = t[("pitch-step", "quasi-static")]
    assert ps["reduction_exact"] == pytest.approx(1 - 10.5 / 56.3) and ps["verdict_exact"] == "met"
    assert ps["verdict_desat"] == "impossible"  # floor 10.41 > 0.7 x 10.4
    assert d["bench"]["c_p99"] == 14900.0 and d["bench"]["excess"][0]["method"] == "wls"
    assert [tr.name for tr in figs[0].data] == list(C.ALLOCATORS)
    html = _env().get_template("allocation.html.j2").render(allocation=[d])
    assert "impossible" in html and "14.9" in html and "pitch-step" in html and 'id="fig1"' in html


def test_hostile_folders_are_refused_or_escaped(tmp_path):
    rows = _rows()
    rows[1]["status"] = "<script>alert(1)</script>"
    rows[2]["allocator"] = "<img src=x>"       # unknown name: the row is dropped
    rows[3]["peak_att_deg"] = "NaN"            # not a number: shown as "—"
    d = S.allocation_section(0, S.load_allocation(_folder(tmp_path / "a", rows)), lambda f: None)
    assert len(d["rows"]) == 17 and d["rows"][2]["peak_att_deg"] is None
    html = _env().get_template("allocation.html.j2").render(allocation=[d])
    assert "<script>alert" not in html and "&lt;script&gt;" in html and "<img" not in html
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / S.COMPARISON_FILE).write_text(json.dumps({"format": "other/1", "rows": []}), encoding="utf-8")
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / S.COMPARISON_FILE).write_text(json.dumps({"format": C.FORMAT, "rows": [{}] * (S.MAX_ROWS + 1)}),
                                                    encoding="utf-8")
    (tmp_path / "d").mkdir()
    os.symlink(tmp_path / "a" / S.COMPARISON_FILE, tmp_path / "d" / S.COMPARISON_FILE)
    for name, text in (("b", "expected"), ("c", "more than"), ("d", S.COMPARISON_FILE)):  # the link is refused (never followed)
        with pytest.raises(InputError, match=text) as e:
            S.load_allocation(tmp_path / name)
        assert "\n" not in str(e.value)


def test_reaction_compensation_and_priority_are_shown(tmp_path):
    """Rows carry how each flight met the tilt reaction (none / rate / planned) and wls's priority."""
    rows = _rows()
    full = [r for r in rows if r["fidelity"] == "full"]
    for r in full:
        r["reaction_compensation"] = "planned" if r["allocator"] == "wls" else True
        r["priority"] = "strict" if r["allocator"] == "wls" else "weighted"
    rows[1]["reaction_compensation"] = False
    rows[2]["reaction_compensation"] = "<b>x</b>"  # unknown: shown as a dash, never echoed
    d = S.allocation_section(0, S.load_allocation(_folder(tmp_path, rows)), lambda f: "fig")
    got = {(r["scenario"], r["fidelity"], r["allocator"]): (r["reaction"], r["priority"]) for r in d["rows"]}
    assert got[("dash", "full", "wls")] == ("planned", "strict") and got[("dash", "full", "exact")] == ("rate", "weighted")
    assert d["rows"][1]["reaction"] == "none" and d["rows"][2]["reaction"] == "—"
    html = _env().get_template("allocation.html.j2").render(allocation=[d])
    assert "<td>planned</td>" in html and "(strict)" in html and "<b>x</b>" not in html
