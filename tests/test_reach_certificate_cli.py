"""``python -m pipeline.reach_certificate``: a small real run, its tables, and bad input."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from pipeline import reach_certificate


def test_cli_certifies_pairs_and_says_when_the_stage_reaches_nothing(tmp_path: Path, capsys) -> None:
    out = tmp_path / "cert"
    code = reach_certificate.main(["--objects", "aerosol", "remote", "--hands", "barrett", "--every", "20",
                                   "--out", str(out), f"store.path={tmp_path / 'store'}"])
    assert code == 0
    rows = list(csv.DictReader((out / "reach_certificate.csv").open()))
    assert [(r["object"], r["hand"]) for r in rows] == [("aerosol", "barrett"), ("remote", "barrett")]
    for r in rows:
        n = int(r["points"])
        assert n == 25 and int(r["impossible"]) + int(r["possible"]) + int(r["undecided"]) == n
    aerosol, remote = rows
    # The Barrett reaches the aerosol's nozzle from no palm placement: no stage result, said so.
    assert aerosol["reachable"] == "" and aerosol["outcome_reachable"] == ""
    # The remote's few placements: the stage's reachable points are certified possible or undecided, and
    # solutions are witnesses that pass the stage's tests; without a stage result nothing is "missed".
    assert int(remote["reachable"]) <= int(remote["possible"]) + int(remote["undecided"])
    assert int(remote["solutions"]) <= int(remote["possible"]) and int(remote["missed"]) <= int(remote["solutions"])
    assert aerosol["missed"] == ""
    assert int(remote["impossible"]) >= 20
    text = (out / "reach_certificate.md").read_text()
    assert "| aerosol | barrett | f1 | 25 |" in text and "the stage reaches no point" in text
    assert "every 20th of the sample stage's" in text
    assert "wrote" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [(["--every", "0"], "'0': expected a positive number"),
     (["--objects", "kettle"], "unknown object 'kettle'"),
     (["reach.trials=0"], "reach.trials"),
     (["--objects", "drill", "reach.trials=8"], "'reach.trials=8' given as object: config overrides go before"),
     (["--objects", "drill", "--", "--help"], "'--help' given as a config override: expected key=value")],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path: Path, capsys, argv: list[str], message: str) -> None:
    out = tmp_path / "cert"
    with pytest.raises(SystemExit) as exc:
        reach_certificate.main([*argv, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not out.exists()


def test_an_output_folder_that_cannot_be_made_is_refused_before_certifying(tmp_path: Path, capsys, monkeypatch) -> None:
    (tmp_path / "file").write_text("")
    monkeypatch.setattr(reach_certificate, "certify_pair", lambda *args: pytest.fail("certified before --out was made"))
    with pytest.raises(SystemExit) as exc:
        reach_certificate.main(["--objects", "drill", "--hands", "shadow", "--out", str(tmp_path / "file" / "x")])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and len(err.splitlines()) == 1 and "cannot make this folder" in err
