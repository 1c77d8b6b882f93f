"""The Barrett BH-280 on the paper's tasks: its flexion convention against the public models, its role mapping,
and the reach stage on the drills and remotes (the corrected model's frozen spray grasp runs end to end in
tests/test_hardware_e2e.py).

Flexion zero is checked in MuJoCo (mj_kinematics), independently of the torch kinematics, against the public
models' convention (data/hands/barrett/README.md): the public URDF's j12/j22/j32 origins put the open finger's
inner link along the palm plane, pointing radially outward; GraspIt's DH (theta = d + 5 deg from the knuckle link,
then d / 3 + 40 deg for the distal link) and OpenRAVE's barretthand do the same.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from pipeline.config import compose
from stages.hand_model import HandModel
from stages.object_model import load_object
from stages.reach import ReachParams, resolve_functional_finger
from stages.reach import run as run_reach
from stages.sample import SampleParams
from stages.sample import run as run_sample

FINGERS = ("f1", "f2", "f3")


@pytest.fixture(scope="module")
def barrett() -> HandModel:
    return HandModel.load(compose(["+hand=barrett"])["hand"]["metadata"])


def _axis(hand: HandModel, d: mujoco.MjData, link: str) -> tuple[np.ndarray, np.ndarray]:
    """Unit axis (3,) of the link's capsule from its joint outward, and the capsule's far end cap (3,), palm frame."""
    m = hand.mj_model
    g, b = m.geom(link).id, m.body(link).id
    axis = d.geom_xpos[g] - d.xpos[b]
    axis /= np.linalg.norm(axis)
    return axis, d.geom_xpos[g] + axis * (m.geom_size[g][1] + m.geom_size[g][0])


def _pose(hand: HandModel, inner: float, spread: float = 0.0) -> mujoco.MjData:
    """MuJoCo kinematics at flexion ``inner`` on every finger (outer = inner / 3, the MJCF's equalities)."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    for f in FINGERS:
        d.qpos[m.joint(f"{f}_inner").qposadr[0]] = inner
        d.qpos[m.joint(f"{f}_outer").qposadr[0]] = inner / 3.0
    for f in ("f1", "f2"):
        d.qpos[m.joint(f"{f}_spread").qposadr[0]] = spread
    mujoco.mj_kinematics(m, d)
    return d


@pytest.mark.parametrize("spread", [0.0, 1.0])
def test_flexion_zero_is_the_open_flat_finger(barrett: HandModel, spread: float) -> None:
    """At inner = 0 each inner link (its capsule axis) lies in the palm plane pointing away from the palm centre, as
    in the public URDF, GraspIt and OpenRAVE; at pi/2 it stands along the palm normal (+z)."""
    m = barrett.mj_model
    for inner, expected in ((0.0, "outward"), (math.pi / 2, "normal")):
        d = _pose(barrett, inner, spread)
        for f in FINGERS:
            axis, _ = _axis(barrett, d, f"{f}_inner")
            base = d.xpos[m.body(f"{f}_inner").id]  # on the flexion axis
            # Outward: along the knuckle link (spread axis -> flexion axis) for F1 and F2, from the centre for F3.
            root = d.xpos[m.body(f"{f}_knuckle").id] if f != "f3" else np.zeros(3)
            outward = (base - root) * np.array([1.0, 1.0, 0.0])
            outward /= np.linalg.norm(outward)
            if expected == "normal":
                assert axis[2] == pytest.approx(1.0, abs=1e-6), f
            else:
                assert axis @ outward == pytest.approx(1.0, abs=1e-6), f


def test_distal_link_bends_40_deg_plus_a_third_of_the_inner_joint(barrett: HandModel) -> None:
    """GraspIt's coupling: the distal link makes 40 deg + inner / 3 with the inner link (DH theta = d / 3 + 40)."""
    for inner in (0.0, 0.8, 1.6, 2.44):
        d = _pose(barrett, inner)
        for f in FINGERS:
            (a, _), (b, _) = _axis(barrett, d, f"{f}_inner"), _axis(barrett, d, f"{f}_outer")
            assert math.degrees(math.acos(np.clip(a @ b, -1, 1))) == pytest.approx(40.0 + math.degrees(inner) / 3, abs=0.01)


def test_a_closed_finger_stays_in_front_of_the_palm(barrett: HandModel) -> None:
    """Over the whole flexion range no pad or fingertip goes behind the palm face (z < 0); with the zero standing
    the finger up, 2.44 rad put the pads 67 mm inside the palm."""
    m = barrett.mj_model
    for inner in np.linspace(0.0, 2.44, 25):
        d = _pose(barrett, float(inner))
        for f in FINGERS:
            _, tip = _axis(barrett, d, f"{f}_outer")
            assert d.site_xpos[m.site(f"{f}_pad").id][2] > 0.0 and tip[2] > 0.0, (f, inner)
    closed = _pose(barrett, 2.44)
    pads = np.array([closed.site_xpos[m.site(f"{f}_pad").id] for f in FINGERS])
    assert np.all(pads[:, 2] < 0.03)  # a closed fist: pads within 3 cm of the palm face


def test_the_thumb_role_maps_to_a_coupled_finger(barrett: HandModel) -> None:
    """The paper's Barrett presses with one of the coupled fingers for every object; the remote's thumb role included."""
    assert barrett.meta.roles == {"index": "f1", "thumb": "f1"}
    assert set(barrett.meta.functional_fingers) == {"f1", "f2"}
    for name in ("remote", "remote_slim", "drill", "aerosol"):
        assert resolve_functional_finger(barrett, load_object(compose([f"+object={name}"])["object"])) == "f1"


@pytest.mark.parametrize("name", ["drill", "ycb_drill", "remote", "remote_slim"])
def test_the_reach_stage_finds_placements_for_the_drills_and_remotes(barrett: HandModel, name: str) -> None:
    """Default reach parameters (500 points, 64 trials): measured 3, 2, 3 and 19 reachable points (seed 0)."""
    cfg = compose([f"+object={name}", "+hand=barrett"])
    obj = load_object(cfg["object"])
    samples = run_sample(SampleParams.from_config(cfg["sample"]), obj, 0)
    reach = run_reach(ReachParams.from_config(cfg["reach"]), samples, obj, barrett, "f1", 0)
    assert reach.reachable.any()
    assert np.all(reach.penetration[reach.reachable] <= 0.002)
