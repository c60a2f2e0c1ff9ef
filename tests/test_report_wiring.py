"""The page includes the fidelity and allocation sections when given their folders (the wiring of
report/html.py: each section's own numbers are tested in test_fidelity_section / test_alloc_report)."""

from __future__ import annotations


import tiltquad as tq
from test_alloc_report import _folder as allocation_folder
from tiltquad.report import build_report
from tiltquad.report import fidelity_section as fs
from tiltquad.report._load import load_folder
from tiltquad.report.sections import Context, num

P = tq.VehicleParams.default()


def test_fidelity_and_allocation_sections_reach_the_page(tmp_path):
    qs_dir, full_dir = fs.fly_both("hover-recovery", P, tmp_path / "fid", t_final=0.5)
    alloc = allocation_folder(tmp_path / "alloc")
    page = build_report([qs_dir, full_dir, alloc], out=tmp_path / "report.html").read_text(encoding="utf-8")
    assert '<section id="fidelity">' in page and '<section id="allocation">' in page
    assert 'href="#fidelity"' in page and 'href="#allocation"' in page
    sec = fs.fidelity_section(0, load_folder(qs_dir), load_folder(full_dir), Context().add)
    assert num(sec["peak_position_m"], 4) in page
    assert "hover-recovery-full" in page  # the two flights are flights of section 5 too


def test_without_those_folders_there_are_no_such_sections(tmp_path):
    qs_dir, _ = fs.fly_both("hover-recovery", P, tmp_path / "fid", t_final=0.5)
    page = build_report([qs_dir], out=tmp_path / "report.html").read_text(encoding="utf-8")
    assert '<section id="fidelity">' not in page and '<section id="allocation">' not in page
