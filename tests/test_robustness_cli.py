"""The `tiltquad robustness` command (tiltquad.robustness.run)."""

from __future__ import annotations

import pytest

import tiltquad as tq
from tiltquad import _rundir
from tiltquad import robustness as rb

P = tq.VehicleParams.default()
OP = tq.hover(P)
XYZ = ("xE", "yE", "zE")


def test_cli_robustness_writes_the_run_and_refuses_a_foreign_folder(tmp_path, capsys):
    import json

    from tiltquad.cli import main

    out = tmp_path / "rob"
    args = ["robustness", "--flights", "1000", "--worst-samples", "6", "--worst-generations", "2",
            "--certified-samples", "64", "-o", str(out)]
    assert main(args) == 0
    files = sorted(p.name for p in out.iterdir())
    assert files == ["disk_margin.png", "margins.txt", "region_maps.png", "robustness.json", "tiltquad-run.json"]
    doc = json.loads((out / "robustness.json").read_text())
    assert doc["margins_input"]["alpha"] == pytest.approx(rb.margins(
        tq.design_default(P, OP, integral=XYZ), P).alpha, rel=1e-12)
    assert doc["worst_case"]["value"] <= doc["worst_case"]["start_value"]
    assert doc["sampled_region"]["n_flights"] == 1000
    assert "all" in capsys.readouterr().out
    # the run-folder rule of every command (tiltquad._rundir.check_target): an earlier robustness
    # run is replaced, a foreign folder refused before anything is computed unless --force
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    assert main(args[:-1] + [str(foreign)]) == 2 and (foreign / "notes.txt").read_text() == "keep"
    assert "is not empty and is not a tiltquad robustness run" in capsys.readouterr().err
    sim = tmp_path / "sim"
    _rundir.write_marker(sim.mkdir() or sim, "simulate")
    assert main(args[:-1] + [str(sim)]) == 2 and "holds a tiltquad simulate run" in capsys.readouterr().err
    assert main(args) == 0 and (out / "robustness.json").read_text() != ""   # its own earlier run: replaced
    capsys.readouterr()
    bad = tmp_path / "bad.toml"
    bad.write_text("[params]\nm = 3\n")
    assert main(args[:-2] + ["--uncertainty", str(bad), "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bad.toml" in err[0] and not (tmp_path / "x").exists()


def _doc():
    m = rb.margins(tq.design_default(P, OP, integral=XYZ), P, omega=[1.0, 10.0, 38.0, 100.0])
    return {"margins_input": m.to_dict(),
            "worst_case": {"value": 0.64, "start_value": 0.645, "method": "16 Monte Carlo samples",
                           "vertex": {"param_m": 0.7}, "box": {"param_m": [0.65, 0.72]}},
            "certified_region": {"c": 7.9e-4, "axis_offsets": {"phi": 0.0026}},
            "sampled_region": {"n_flights": 1000, "fraction": 0.33, "axis_reach": {"phi": [-3.1, 3.1]},
                               "maps": {"phi-theta": {"phi": [-1.0, 1.0], "theta": [-1.0, 0.0, 1.0],
                                                      "recovered": [[True, False, True], [True, True, True]]}}},
            "ratio_certified_to_sampled": {"phi": 0.00084}}


def test_report_gains_a_robustness_section(tmp_path):
    import json

    from tiltquad.report.html import build_report

    folder = tmp_path / "rob"
    folder.mkdir()
    doc = _doc()
    doc["margins_input"]["loops"]["<script>x</script>"] = doc["margins_input"]["loops"]["Omega1"]
    (folder / "robustness.json").write_text(json.dumps(doc))
    page = build_report([folder], out=tmp_path / "rep").read_text()
    sec = page[page.index('<section id="robustness">'):]
    sec = sec[:sec.index("</section>")]
    assert "7. Robustness" in sec and 'href="#robustness"' in page
    assert f"α = {doc['margins_input']['alpha']:.4g}" in sec and "all (MIMO)" in sec and "param_m" in sec and "0.00084" in sec
    assert sec.count('data-fig="fig') == 2                 # disk margin vs frequency, one region map
    assert "<script>x</script>" not in page and "&lt;script&gt;x&lt;/script&gt;" in sec


def test_report_refuses_a_malformed_robustness_json(tmp_path):
    from tiltquad.report.html import build_report

    folder = tmp_path / "rob"
    folder.mkdir()
    (folder / "robustness.json").write_text('{"margins_input": 3}')
    with pytest.raises(tq.errors.InputError, match="robustness.json: expected an object"):
        build_report([folder], out=tmp_path / "rep")
    (folder / "robustness.json").write_text("{not json")
    with pytest.raises(tq.errors.InputError, match="not valid UTF-8 JSON"):
        build_report([folder], out=tmp_path / "rep")
    (folder / "robustness.json").write_text("[" * 100_000 + "]" * 100_000)  # nested past Python's recursion limit
    with pytest.raises(tq.errors.InputError, match="not valid UTF-8 JSON"):
        build_report([folder], out=tmp_path / "rep")


def test_file_strings_in_map_titles_are_escaped():
    """plotly renders <a href> and style in titles: the map keys of robustness.json and the label
    of an envelope map reached them as markup (a live external link in the report)."""
    from tiltquad.report.envelope_section import _map_figure as envelope_map
    from tiltquad.report.robustness_section import _map_figure as robustness_map

    evil = '<a href="https://evil.example/x" style="font-size:80px">CLICK</a>'
    fig = robustness_map("k", {evil: [0.0, 1.0], "m": [0.0, 1.0, 2.0], "recovered": [[True] * 3, [False] * 3]})
    texts = [fig.layout.title.text, fig.layout.xaxis.title.text, fig.layout.yaxis.title.text]
    assert all("<a" not in t for t in texts) and "&lt;a href=" in texts[0] + texts[2]
    fig = envelope_map({"label": evil, "phi_deg": [0.0, 1.0], "theta_deg": [0.0], "margin": [[0.1], [0.2]]})
    assert "<a" not in fig.layout.title.text and "&lt;a href=" in fig.layout.title.text
