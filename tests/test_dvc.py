"""DVC: the generated dvc.yaml matches the stage graph, and `dvc repro` reruns only what a change touches.

The repro test copies the project's tracked files into a temporary git repository, generates a
small dvc.yaml (one object, one hand, the cached stages) with a small sample stage, runs
``dvc repro``, changes one planner parameter and checks that only the plan stage (and what
follows it) reruns.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline.config import PROJECT_ROOT
from pipeline.dvc_stages import dvc_stages, main, stage_code
from pipeline.stage_graph import STAGES

#: The stages DVC declares: every cached one (execute drives a robot).
DVC_STAGES = [name for name, spec in STAGES.items() if spec.cached]


def test_stage_code_follows_imports() -> None:
    files = stage_code("stages.reach")
    assert "stages/reach.py" in files and "stages/kinematics.py" in files and "stages/manipulability.py" in files
    assert "stages/cluster.py" not in files
    assert all((PROJECT_ROOT / f).exists() for f in files)


def test_generated_stages_follow_the_graph() -> None:
    doc = dvc_stages(["drill", "remote"], ["shadow", "barrett"], DVC_STAGES)
    stages = doc["stages"]
    assert list(stages) == DVC_STAGES
    assert stages["sample"]["matrix"] == {"object": ["drill", "remote"]}  # the sample stage does not read the hand
    assert list(stages["reach"]["foreach"]) == ["drill-shadow", "drill-barrett", "remote-shadow", "remote-barrett"]
    assert stages["reach"]["foreach"]["drill-barrett"] == {"object": "drill", "hand": "barrett", "assets": "data/hands/barrett"}
    left_out = dvc_stages(["drill", "remote"], ["shadow", "barrett"], DVC_STAGES, [("remote", "shadow")])["stages"]
    assert left_out["sample"]["matrix"] == {"object": ["remote"]}
    assert list(left_out["cluster"]["foreach"]) == ["remote-shadow"]
    for name, stage in stages.items():
        stage = stage.get("do", stage)
        assert stage["params"] == [{"conf/config.yaml": list(STAGES[name].reads)}]
        for upstream in STAGES[name].inputs:
            assert any(d.startswith(f"outputs/dvc/{upstream}/") and d.endswith("keys.json") for d in stage["deps"])


def test_committed_dvc_yaml_is_current() -> None:
    """dvc.yaml is the generator's output over the shipped pairs it declares (regenerate after graph changes)."""
    committed = yaml.safe_load((PROJECT_ROOT / "dvc.yaml").read_text())
    pairs = [(v["object"], v["hand"]) for v in committed["stages"]["reach"]["foreach"].values()]
    objects = list(dict.fromkeys(o for o, _ in pairs))
    hands = list(dict.fromkeys(h for _, h in pairs))
    assert committed == dvc_stages(objects, hands, list(committed["stages"]), pairs)
    assert list(committed["stages"]) == DVC_STAGES
    assert set(objects) == {"drill", "spray", "spray_small", "aerosol", "remote", "remote_slim", "ycb_drill", "ycb_spray"}


def test_execute_is_not_a_dvc_stage(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--objects", "remote", "--hands", "shadow", "--stages", "execute", "-o", str(tmp_path / "d.yaml")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: stage 'execute' drives a robot") and err.count("\n") == 1
    assert not (tmp_path / "d.yaml").exists()


def test_an_output_in_no_folder_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("")
    out = tmp_path / "file" / "dvc.yaml"
    assert main(["--objects", "remote", "--hands", "shadow", "--skip-unreachable", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: --output '{out}'") and "is not a folder" in err and err.count("\n") == 1


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{cmd}: {proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


def test_repro_reruns_only_what_a_parameter_change_touches(tmp_path: Path) -> None:
    repo = tmp_path / "repo"
    tracked = subprocess.run(["git", "ls-files"], cwd=PROJECT_ROOT, capture_output=True, text=True, check=True)
    for rel in tracked.stdout.split():
        if (PROJECT_ROOT / rel).is_file():
            (repo / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(PROJECT_ROOT / rel, repo / rel)
    cfg_path = repo / "conf" / "config.yaml"
    cfg = cfg_path.read_text()
    for old, new in [("  points: 500 ", "  points: 120 "), ("  surface_samples: 20000", "  surface_samples: 4000")]:
        assert old in cfg
        cfg = cfg.replace(old, new)
    cfg_path.write_text(cfg)
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env['PATH']}"
    env.update(GIT_AUTHOR_NAME="t", GIT_AUTHOR_EMAIL="t@t", GIT_COMMITTER_NAME="t", GIT_COMMITTER_EMAIL="t@t")
    dvc = [str(Path(sys.executable).parent / "dvc")]
    _run([sys.executable, "-m", "pipeline.dvc_stages", "--objects", "remote", "--hands", "shadow",
          "--stages", *DVC_STAGES, "-o", str(repo / "dvc.yaml")], repo, env)
    (repo / "dvc.lock").unlink(missing_ok=True)  # the project's lock is of the full dvc.yaml, not this small one
    _run(["git", "init", "-q"], repo, env)
    assert (repo / ".dvc" / "config").exists()  # the project is a DVC repository (committed .dvc/)
    _run(["git", "add", "-A"], repo, env)
    _run(["git", "commit", "-qm", "init"], repo, env)

    first = _run([*dvc, "repro"], repo, env).stdout
    for name in DVC_STAGES:
        assert f"Running stage '{name}@" in first
    assert (repo / "dvc.lock").exists()
    assert "up to date" in _run([*dvc, "status"], repo, env).stdout.lower()

    # One planner parameter: the plan stage and what follows rerun, nothing upstream.
    assert "  omega: 0.1 " in cfg_path.read_text()
    cfg_path.write_text(cfg_path.read_text().replace("  omega: 0.1 ", "  omega: 0.2 "))
    status = _run([*dvc, "status"], repo, env).stdout
    assert "plan@" in status and all(f"{s}@" not in status for s in ("sample", "reach", "cluster"))
    second = _run([*dvc, "repro"], repo, env).stdout
    assert "Running stage 'plan@remote-shadow'" in second and "Running stage 'simulate@remote-shadow'" in second
    assert all(f"Running stage '{s}@" not in second for s in ("sample", "reach", "cluster"))
