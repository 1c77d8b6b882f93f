"""Every shipped hand compiles, steps in MuJoCo without warnings, and documents its numbers."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from pipeline.config import PROJECT_ROOT, available_options, compose
from stages.hand_model import HandModel

HAND_DIRS = sorted(p for p in (PROJECT_ROOT / "data/hands").iterdir() if p.is_dir())


def test_every_hand_folder_is_complete() -> None:
    assert {p.name for p in HAND_DIRS} >= {"shadow_lite", "barrett"}
    for folder in HAND_DIRS:
        readme = (folder / "README.md").read_text()
        assert "source" in readme.lower() and "License" in readme
        HandModel.load(folder / "grasp.yaml")


@pytest.mark.parametrize("folder", HAND_DIRS, ids=lambda p: p.name)
def test_hand_steps_without_warnings(folder: Path) -> None:
    hand = HandModel.load(folder / "grasp.yaml")
    m = hand.mj_model
    d = mujoco.MjData(m)
    assert m.nu == hand.n_dof  # one actuator per actuated DOF
    rng = np.random.default_rng(0)
    for _ in range(4):
        d.ctrl[:] = rng.uniform(m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1])
        for _ in range(250):
            mujoco.mj_step(m, d)
    assert [int(d.warning[i].number) for i in range(len(d.warning))] == [0] * len(d.warning)
    assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
    # Joints stay within their limits (up to the soft-constraint margin).
    lo, hi = m.jnt_range[:, 0], m.jnt_range[:, 1]
    assert np.all(d.qpos >= lo - 0.05) and np.all(d.qpos <= hi + 0.05)


def test_hand_configs_point_at_shipped_hands() -> None:
    assert set(available_options("hand")) >= {"shadow", "barrett"}
    for name in available_options("hand"):
        cfg = compose([f"+hand={name}"])
        hand = HandModel.load(cfg["hand"]["metadata"])
        assert hand.name == cfg["hand"]["name"]
        weights = hand.meta.energy_weights
        assert sum(weights.values()) == pytest.approx(1.0)
