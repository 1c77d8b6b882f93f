"""The gallery (pipeline/gallery.py): a small real run of one object with both hands, and its tables."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from test_figures import magenta_pixels

from pipeline import gallery
from pipeline.gallery import BEGIN, END, GRASP_SIZE, HEATMAP_SIZE, PairResult, readme_table, replace_block

#: Small settings: sample, reach and plan of one pair take well under a minute on 2 cores.
TINY = (
    "sample.points=120",
    "sample.surface_samples=3000",
    "sample.sdf_spacing=0.005",
    "reach.trials=16",
    "plan.steps=70",
    "plan.chains=4",
)
README_TEXT = f"# Project\n\nintro\n\n### Gallery\n\n{BEGIN}\nold table\n{END}\n\n### Next\n\nend\n"


def test_gallery_renders_figures_and_fills_the_tables(tmp_path: Path) -> None:
    out, readme = tmp_path / "docs" / "figures", tmp_path / "README.md"
    readme.write_text(README_TEXT)
    out.mkdir(parents=True)
    stale = out / "grasp_aerosol_barrett.png"
    stale.write_bytes(b"old figure")
    lines: list[str] = []
    results = gallery.main(
        ["--objects", "aerosol", "--out", str(out), "--readme", str(readme),
         f"store.path={tmp_path / 'store'}", *TINY],
        log=lines.append,
    )
    assert [(r.object, r.hand) for r in results] == [("aerosol", "shadow"), ("aerosol", "barrett")]
    shadow, barrett = results
    # Shadow: both figures, of the documented sizes, and a plan verdict in the text.
    assert shadow.heatmap == "heatmap_aerosol_shadow.png" and shadow.grasp == "grasp_aerosol_shadow.png"
    assert Image.open(out / shadow.heatmap).size == HEATMAP_SIZE
    assert Image.open(out / shadow.grasp).size == GRASP_SIZE
    # The grasp's contacts are drawn as in a run folder's figure: magenta below the caption band.
    band = max(56, GRASP_SIZE[1] // 6)
    assert magenta_pixels(np.asarray(Image.open(out / shadow.grasp).convert("RGB"))[band:]) > 0
    assert "reachable" in shadow.heatmap_text
    assert shadow.grasp_text.startswith("functional grasp in" if shadow.functional else "no functional grasp in")
    # The Barrett's F1 reaches the aerosol's nozzle from no palm placement: said so, no figure, the stale one gone.
    assert barrett.heatmap is None and barrett.grasp is None and "from no palm placement" in barrett.heatmap_text
    assert not stale.exists()
    assert sorted(p.name for p in out.iterdir()) == ["README.md", shadow.grasp, shadow.heatmap]

    # The README's block holds one row for the object, both figures linked by paths that exist.
    text = readme.read_text()
    assert text.startswith("# Project\n\nintro\n\n### Gallery\n\n") and text.endswith("### Next\n\nend\n")
    assert "old table" not in text
    block = text[text.index(BEGIN) + len(BEGIN) : text.index(END)].strip().splitlines()
    assert block[0] == "| object | Shadow Hand Lite | Barrett BH-280 |" and len(block) == 3
    row = block[2]
    assert row.startswith("| aerosol | ") and "from no palm placement" in row
    for name in (shadow.heatmap, shadow.grasp):
        assert f'src="docs/figures/{name}"' in row and (readme.parent / "docs" / "figures" / name).is_file()
    # The figure folder's table: one row per pair, relative links.
    table = (out / "README.md").read_text()
    assert f"![{shadow.grasp}]({shadow.grasp})" in table and "| aerosol | barrett | no heatmap:" in table
    assert any(line.startswith("gallery of 2 pairs") for line in lines)


def test_readme_table_and_block() -> None:
    results = [
        PairResult("drill", "shadow", "h_d_s.png", "g_d_s.png", "10 % reachable", "functional grasp in 1/1: E 1",
                   functional=True),
        PairResult("drill", "barrett", None, None, "no heatmap: reachable fraction 0 | of 500", "no grasp"),
        PairResult("spray", "shadow", "h_s_s.png", None, "5 % reachable", "no grasp: plan failed"),
    ]
    rows = readme_table(results, prefix="figs/")
    assert rows[0] == "| object | Shadow Hand Lite | Barrett BH-280 |"
    assert len(rows) == 4 and rows[2].startswith("| drill | ") and rows[3].startswith("| spray | ")
    assert '<img src="figs/h_d_s.png"' in rows[2] and '<img src="figs/g_d_s.png"' in rows[2]
    assert "reachable fraction 0 \\| of 500" in rows[2], "a | inside a cell is escaped"
    assert rows[2].count(" | ") == 2  # three cells: object and two hands
    assert "no grasp: plan failed" in rows[3] and rows[3].endswith("| - |"), "spray x barrett was not run"
    assert replace_block(f"a\n{BEGIN}\nx\n{END}\nb", ["new"]) == f"a\n{BEGIN}\nnew\n{END}\nb"
    with pytest.raises(ValueError, match="no <!-- gallery -->"):
        replace_block("no markers", ["new"])


def test_bad_arguments_write_nothing(tmp_path: Path) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    out = tmp_path / "figures"
    for argv in (
        ["--objects", "teapot", "--out", str(out), "--no-readme"],
        ["--hands", "robotiq", "--out", str(out), "--no-readme"],
        ["--objects", "drill", "--out", str(out), "--readme", str(readme)],
        ["--objects", "drill", "--out", str(out), "--no-readme", "--bogus"],
        ["--objects", "drill", "--out", str(readme / "figures"), "--no-readme"],  # a folder inside a file
        ["--objects", "drill", "--out", str(out), "--readme", str(tmp_path / "nosuch.md")],
    ):
        with pytest.raises(SystemExit) as exc:
            gallery.main(argv)
        assert exc.value.code == 2
    assert not out.exists() and readme.read_text() == "no markers here\n"
