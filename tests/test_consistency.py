"""The consistency command (pipeline/consistency.py): Table I with its "passes simulation" column, Table II in
simulation, and the rollout GIFs.

The end-to-end run is tiny (2 planner attempts of a few dozen steps on one pair, a coarse decomposition) and
its columns are checked against the simulate stage's results computed here directly from the planner's
artifact. The counting is checked on the Barrett power grasp of a bar from tests/test_simulate.py (built
from the hand's geometry alone), whose outcome is known: the grasp holds, the opened hand drops the bar.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from PIL import Image
from test_simulate import HANDS, build_power_grasp, cylinder

from pipeline import consistency
from pipeline.config import compose
from pipeline.consistency import BestGrasps, Pair, Row, main, markdown, pair_args, simulate_pair, table_ii_lines
from pipeline.contact_report import VERDICTS
from pipeline.rollout_views import grasp_to_show
from pipeline.runner import run_pipeline
from pipeline.stage_graph import decomposition_cache
from pipeline.store import ArtifactStore
from stages.artifacts import Grasps, SimResults
from stages.hand_model import HandModel
from stages.object_model import ObjectModel, load_object
from stages.simulate import GraspInput, SimulateParams, run, table_ii_csv

TINY = (
    "plan.steps=40", "plan.chains=8", "plan.best_k=2", "plan.finish_k=2", "reach.trials=16",
    "simulate.max_hulls=4", "simulate.decomposition_threshold=0.1",
)
README = "# title\n\n## Planning and simulation\n\ntext before\n<!-- rollouts -->\nold table\n<!-- /rollouts -->\nafter\n"


def _csv(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(path.read_text())))


@dataclasses.dataclass(frozen=True)
class TinyRun:
    folder: Path
    overrides: tuple[str, ...]
    printed: str


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> TinyRun:
    folder = tmp_path_factory.mktemp("consistency")
    (folder / "README.md").write_text(README)
    overrides = (f"store.path={folder / 'store'}", *TINY)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main([
            "--objects", "spray_small", "--hands", "shadow", "--attempts", "2", "--out", str(folder / "out"),
            "--rollouts", str(folder / "gifs"), "--readme", str(folder / "README.md"), "--gif-size", "64x48",
            "--gif-every", "100", *overrides,
        ])
    assert code == 0
    return TinyRun(folder, overrides, buf.getvalue())


@pytest.fixture(scope="module")
def direct(tiny: TinyRun) -> tuple[Grasps, np.ndarray, SimResults]:
    """The planner's artifact (from the run's store), its attempts' rank-0 rows and their simulation, done here."""
    cfg = compose(pair_args("spray_small", "shadow", 2, tiny.overrides))
    result = run_pipeline(cfg, run_dir=None, show_progress=False, log=lambda line: None)
    assert result.status()["plan"] == "cached"  # the run's own artifact
    grasps: Grasps = result.artifacts["plan"]
    rows = np.array([int(np.flatnonzero((grasps.attempt == a) & (grasps.rank == 0))[0]) for a in range(2)])
    obj, hand = result_models(cfg)
    inputs = [GraspInput(grasps.T_object_palm[i], grasps.joints[i]) for i in rows]
    sim = run(SimulateParams.from_config(cfg["simulate"]), inputs, obj, hand, grasps.finger, decomposition_cache(cfg))
    return grasps, rows, sim


def result_models(cfg: dict[str, Any]) -> tuple[ObjectModel, HandModel]:
    return load_object(cfg["object"]), HandModel.load(cfg["hand"]["metadata"])


def test_failures_table_names_each_attempts_first_failed_check(tiny: TinyRun) -> None:
    text = (tiny.folder / "out" / "failures.md").read_text()
    row = next(line for line in text.splitlines() if line.startswith("| spray_small | shadow |"))
    # A palm that does not touch is said how far off it is and how it faces: "..., palm off 12.3 mm, facing along".
    verdicts = [re.sub(r"(palm off) \d+\.\d mm(, facing (against|along|across))?$", r"\1", cell.strip())
                for cell in row.strip("|").split("|")[2:]]
    assert len(verdicts) == 2 and set(verdicts) <= set(VERDICTS)
    table = _csv(tiny.folder / "out" / "consistency.csv")[0]
    # The verdicts agree with Table I's own counts: functional grasps, and the pad off the part.
    assert verdicts.count("functional grasp") == int(table["successes"])
    assert verdicts.count("pad off the part") == 2 - int(table["functional_pad"])
    totals = next(line for line in text.splitlines() if line.startswith("| shadow |"))
    assert [int(x) for x in totals.strip("|").split("|")[1:]] == [verdicts.count(v) for v in VERDICTS]


def test_failures_table_says_how_far_off_a_palm_that_does_not_touch_is() -> None:
    row = Row("remote", "barrett", 3, 1, 3, 1, 1, 2.0, "computed", "")
    verdicts = ["functional grasp", "holding one-sided, palm off", "holding closure missing, palm on"]
    pair = Pair(row, verdicts=verdicts, palm_gaps=[0.0001, 0.02894, -0.0002], palm_facings=["along", "along", None])
    lines = consistency.failure_lines([pair], 3, [], simulate=False)
    cells = next(line for line in lines if line.startswith("| remote | barrett |")).strip("|").split("|")[2:]
    assert [c.strip() for c in cells] == [
        "functional grasp", "holding one-sided, palm off 28.9 mm, facing along", "holding closure missing, palm on"]
    totals = [line for line in lines if line.startswith("| barrett |")]
    assert totals[0].strip("|").split("|")[1:] == [" 1 ", " 0 ", " 0 ", " 1 ", " 0 ", " 0 ", " 1 "]
    # The palm-off closure misses by facing: only the miss counts, not the functional grasp's palm.
    assert totals[1].strip("|").split("|")[1:] == [" 0 ", " 1 ", " 0 "]


def test_the_passes_simulation_column_counts_the_functional_grasps_that_pass(
    tiny: TinyRun, direct: tuple[Grasps, np.ndarray, SimResults]
) -> None:
    grasps, rows, sim = direct
    functional = grasps.success[rows]
    (row,) = _csv(tiny.folder / "out" / "consistency.csv")
    assert int(row["successes"]) == int(functional.sum()) == int(grasps.attempt_success.sum())
    assert int(row["passes_simulation"]) == int((sim.passed & functional).sum())
    assert int(row["passes_simulation_all"]) == int(sim.passed.sum())
    md = (tiny.folder / "out" / "consistency.md").read_text()
    header = next(line for line in md.splitlines() if line.startswith("| object |")).split(" | ")
    line = next(line for line in md.splitlines() if line.startswith("| spray_small |")).split(" | ")
    cell = line[header.index("passes simulation")]
    assert cell == f"{int((sim.passed & functional).sum())}/{int(functional.sum())}"
    assert line[header.index("all pass")] == f"{int(sim.passed.sum())}/2"
    assert "# Planner consistency" in tiny.printed and "# Disturbance test" in tiny.printed


def test_table_ii_is_the_simulations_figures_beside_the_papers(
    tiny: TinyRun, direct: tuple[Grasps, np.ndarray, SimResults]
) -> None:
    _, _, sim = direct
    (row,) = _csv(tiny.folder / "out" / "table_ii.csv")
    assert (row["object"], row["hand"]) == ("spray_small", "shadow_lite")
    assert (int(row["successes"]), int(row["trials"])) == (int(sim.passed.sum()), 2)
    dev = 100 * sim.disturb_deviation[sim.passed].ravel()  # cm, every passing grasp's six directions
    if dev.size:
        assert float(row["deviation_mean_cm"]) == pytest.approx(dev.mean())
        assert float(row["collapse_mean_n"]) == pytest.approx(sim.collapse_force[sim.passed].mean())
    else:
        assert row["deviation_mean_cm"] == row["collapse_mean_n"] == ""
    # The paper's small spray (b): 133 g, 30/30, 0.61 +- 0.38 cm, 23.54 +- 5.0 N on the real Shadow Hand Lite.
    assert (row["paper_object"], row["paper_weight_g"], row["paper_successes"]) == ("b", "133", "30")
    assert float(row["paper_collapse_mean_n"]) == 23.54
    md = (tiny.folder / "out" / "table_ii.md").read_text()
    assert f"| spray_small | shadow_lite | {int(sim.passed.sum())}/2 |" in md
    assert "| b (133 g) | 30/30 | 0.61 ± 0.38 | 23.54 ± 5.00 |" in md


def test_the_rollout_gif_shows_the_chosen_grasp_and_the_readme_links_it(
    tiny: TinyRun, direct: tuple[Grasps, np.ndarray, SimResults]
) -> None:
    _, _, sim = direct
    gif = tiny.folder / "gifs" / "rollout_spray_small_shadow_lite.gif"
    with Image.open(gif) as im:
        assert im.size == (64, 48) and im.n_frames >= 2
    shown = grasp_to_show(sim)
    readme = (tiny.folder / "README.md").read_text()
    link = f"| spray_small | shadow | {shown} | [{gif.name}](gifs/{gif.name}) |"
    assert link in readme
    assert "old table" not in readme
    assert readme.startswith("# title\n\n## Planning and simulation\n\ntext before\n<!-- rollouts -->\n")
    assert readme.endswith("<!-- /rollouts -->\nafter\n")
    assert f"[{gif.name}]({gif.name})" in (tiny.folder / "gifs" / "README.md").read_text()


# ----------------------------------------------------------------------------------------------
# Counting on grasps of known outcome


def test_functional_grasps_that_pass_are_counted_apart_from_the_others(tmp_path: Path) -> None:
    barrett = HandModel.load(HANDS / "barrett" / "grasp.yaml")
    grasp = build_power_grasp(barrett)
    bar = cylinder(tmp_path, grasp.f1_contact, band=grasp.f1_contact[0])
    opened = np.zeros(barrett.n_joints)
    # Attempts: the power grasp (holds), the opened hand (drops the bar), the power grasp again, each
    # with the planner's functional verdict given here: the third is called not functional.
    best = BestGrasps(
        T_object_palm=np.stack([grasp.T_object_palm] * 3), joints=np.stack([grasp.q, opened, grasp.q]),
        attempt=np.arange(3), functional=np.array([True, True, False]), joint_names=list(barrett.joint_names),
        finger="f1", object_name=bar.name, object_hash=bar.content_hash(), hand_name=barrett.name,
    )
    cfg = compose([f"store.path={tmp_path / 'store'}"])
    row = Row("bar", "barrett", 3, 2, 2, 2, 2, 1.0, "computed", "")
    pair = simulate_pair(Pair(row, cfg, best, obj=bar, hand=barrett))
    assert pair.sim is not None and pair.sim.passed.tolist() == [True, False, True]
    assert (pair.row.sim_passed, pair.row.sim_any) == (1, 2)
    lines = markdown([pair.row], 3, [])
    assert "| bar | - | barrett | 2/3 | 67 % | - | 2/3 | 2/3 | 2/3 | 1/2 | 2/3 | 1.00 |" in "\n".join(lines)
    assert "| barrett | 1 | 66.67 % | 86.67 % | 1/2 |" in lines
    table = "\n".join(table_ii_lines([pair], 3, []))
    assert "| bar | barrett | 2/3 |" in table
    csv_row = next(csv.DictReader(io.StringIO(table_ii_csv([pair.sim], consistency.PAPER_LETTER))))
    dev = 100 * pair.sim.disturb_deviation[[0, 2]].ravel()
    assert float(csv_row["deviation_mean_cm"]) == pytest.approx(dev.mean())
    assert csv_row["paper_object"] == ""  # no counterpart in the paper


def test_a_pair_that_cannot_be_planned_says_why_in_every_table(tmp_path: Path) -> None:
    # The Barrett's F1 reaches the aerosol's nozzle from no palm placement (data/hands/barrett/README.md).
    pair = simulate_pair(consistency.plan("aerosol", "barrett", 5, [f"store.path={tmp_path / 'store'}"]))
    why = "reaches the functional point of 'aerosol' from no palm placement"
    assert pair.sim is None and pair.row.successes is None and why in pair.row.note
    line = next(x for x in markdown([pair.row], 5, []) if x.startswith("| aerosol |"))
    assert line.startswith("| aerosol | c | barrett | - | - | 80 % | - | - | - | - | - | - | finger 'f1'")
    table = "\n".join(table_ii_lines([pair], 5, []))
    assert "| aerosol | barrett | - | - | - | - | - | - | - | finger 'f1'" in table
    gif = consistency.write_rollout_gif(pair, tmp_path)
    assert gif.path is None and why in gif.note
    assert ArtifactStore(tmp_path / "store").keys("reach") == []  # nothing written from the failing stage on


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--objects", "hammer"], "unknown object 'hammer'"),
        (["--hands", "allegro"], "unknown hand 'allegro'"),
        (["--attempts", "0"], "expected a positive number"),
        (["--gif-size", "320by240"], "expected WIDTHxHEIGHT"),
        (["--gif-fps", "-3"], "expected a positive number"),
        (["--readme", "README.md"], "--readme needs --rollouts"),
        (["--no-simulate", "--rollouts", "x"], "--rollouts needs the simulation"),
        (["plan.stepz=3"], "plan.stepz"),
        (["simulate.timestep=-1"], "simulate.timestep = -1"),
        (["+hand=shadow"], "'+hand=shadow' given as a config override: choose the hands with --hands"),
        (["hand.metadata=nosuch.yaml"], "hand metadata file 'nosuch.yaml' does not exist"),
        (["object.friction=-1"], "friction = -1"),  # an object setting: checked before planning any pair
        (["--objects", "drill", "spray", "--", "object.mesh.params.grip_width=0.04"],
         "Could not override 'object.mesh.params.grip_width'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    argv: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path / "out"), *argv])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and needle in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("flag", ["--out", "--rollouts"])
def test_an_output_folder_that_cannot_be_made_is_refused_before_planning(
    flag: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "file").write_text("")
    monkeypatch.setattr(consistency, "plan", lambda *args: pytest.fail("planned before the output folder was made"))
    argv = ["--objects", "spray_small", "--hands", "barrett", "--out", str(tmp_path / "out"),
            flag, str(tmp_path / "file" / "x")]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1
    assert err.startswith(f"error: {flag} '{tmp_path / 'file' / 'x'}': cannot make this folder")


def test_a_readme_without_markers_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    readme = tmp_path / "README.md"
    readme.write_text("# no markers\n")
    with pytest.raises(SystemExit) as exc:
        main(["--out", str(tmp_path / "out"), "--rollouts", str(tmp_path / "gifs"), "--readme", str(readme)])
    assert exc.value.code == 2 and "<!-- rollouts -->" in capsys.readouterr().err
    assert readme.read_text() == "# no markers\n" and not (tmp_path / "out").exists()
