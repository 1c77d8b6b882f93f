"""DVC: the generated dvc.yaml matches the stage graph, and `dvc repro` reruns only what a change touches.

The repro test copies the project's tracked files into a temporary git repository, generates a
small dvc.yaml (one object, one hand, the implemented stages) with a small sample stage, runs
``dvc repro``, changes one cluster parameter and checks that only the cluster stage (and what
follows it) reruns.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

from pipeline.config import PROJECT_ROOT
from pipeline.dvc_stages import dvc_stages, stage_code
from pipeline.stage_graph import STAGES


def test_stage_code_follows_imports() -> None:
    files = stage_code("stages.reach")
    assert "stages/reach.py" in files and "stages/kinematics.py" in files and "stages/manipulability.py" in files
    assert "stages/cluster.py" not in files
    assert all((PROJECT_ROOT / f).exists() for f in files)


def test_generated_stages_follow_the_graph() -> None:
    doc = dvc_stages(["drill", "remote"], ["shadow", "barrett"], list(STAGES))
    stages = doc["stages"]
    assert list(stages) == list(STAGES)
    assert stages["sample"]["matrix"] == {"object": ["drill", "remote"]}  # the sample stage does not read the hand
    assert list(stages["reach"]["foreach"]) == ["drill-shadow", "drill-barrett", "remote-shadow", "remote-barrett"]
    assert stages["reach"]["foreach"]["drill-barrett"] == {"object": "drill", "hand": "barrett", "assets": "data/hands/barrett"}
    left_out = dvc_stages(["drill", "remote"], ["shadow", "barrett"], list(STAGES), [("remote", "shadow")])["stages"]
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
    assert list(committed["stages"]) == list(STAGES)
    assert set(objects) == {"drill", "spray", "spray_small", "aerosol", "remote", "remote_slim", "ycb_drill", "ycb_spray"}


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
          "--stages", *STAGES, "-o", str(repo / "dvc.yaml")], repo, env)
    _run(["git", "init", "-q"], repo, env)
    _run([*dvc, "init", "-q"], repo, env)
    _run([*dvc, "config", "core.analytics", "false"], repo, env)
    _run(["git", "add", "-A"], repo, env)
    _run(["git", "commit", "-qm", "init"], repo, env)

    first = _run([*dvc, "repro"], repo, env).stdout
    for name in STAGES:
        assert f"Running stage '{name}@" in first
    assert (repo / "dvc.lock").exists()
    assert "up to date" in _run([*dvc, "status"], repo, env).stdout.lower()

    cfg_path.write_text(cfg_path.read_text().replace("  min_cluster_size: 5", "  min_cluster_size: 4"))
    status = _run([*dvc, "status"], repo, env).stdout
    assert "cluster@" in status and "sample@" not in status and "reach@" not in status
    second = _run([*dvc, "repro"], repo, env).stdout
    assert "Running stage 'cluster@remote-shadow'" in second
    assert "Running stage 'sample@" not in second and "Running stage 'reach@" not in second
