"""The hand posed in the object frame (pipeline/posed_hand.py), checked against MuJoCo's own model.

Stand-in placements (:func:`synthetic.synthetic_results`) on a real scan, with both hands.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from synthetic import synthetic_results

from pipeline.config import compose
from pipeline.figures import best_point
from pipeline.posed_hand import hand_joint_values, posed_hand_geoms
from stages.artifacts import ApproachSamples
from stages.hand_model import HandModel
from stages.object_model import ObjectModel


@pytest.fixture(scope="module", params=["shadow", "barrett"])
def hand(request: pytest.FixtureRequest) -> HandModel:
    return HandModel.load(compose([f"+hand={request.param}"])["hand"]["metadata"])


def test_posed_geoms_follow_palm_and_joints(
    scan: tuple[ObjectModel, ApproachSamples], hand: HandModel
) -> None:
    obj, samples = scan
    reach, heatmap = synthetic_results(obj, hand, samples, seed=1)
    i = best_point(heatmap, reach)
    assert i is not None and heatmap.point_refined[i] == heatmap.point_refined.max() > 0
    q = hand_joint_values(hand, reach, i)
    chain = [hand.joint_names.index(n) for n in reach.joint_names]
    assert np.allclose(q[chain], reach.finger_joints[i])
    lo, hi = hand.q_lower.numpy(), hand.q_upper.numpy()
    assert np.all(q >= lo - 1e-12) and np.all(q <= hi + 1e-12)

    T = np.asarray(reach.T_object_palm[i])
    local = posed_hand_geoms(hand, q, np.eye(4))
    placed = posed_hand_geoms(hand, q, T)
    assert len(local) == len(placed) > 0
    for a, b in zip(local, placed, strict=True):
        assert np.allclose(T @ a.T, b.T)
    # The palm body's own geoms sit where the model puts them (palm = model root at the origin).
    model = hand.mj_model
    palm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, hand.meta.palm.body)
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == palm:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            (geom,) = [x for x in local if x.name == name]
            assert np.allclose(geom.T[:3, 3], model.geom_pos[g])
    # Moving the functional finger moves its geoms and nothing else.
    q2 = q.copy()
    q2[chain[-1]] = lo[chain[-1]] if abs(q[chain[-1]] - lo[chain[-1]]) > 0.2 else hi[chain[-1]]
    moved = [not np.allclose(a.T, b.T) for a, b in zip(local, posed_hand_geoms(hand, q2, np.eye(4)), strict=True)]
    assert 0 < sum(moved) < len(moved)
    # The stand-in placement puts the palm's contact point on the approach point, facing it.
    contact = T[:3, :3] @ hand.palm_point.numpy() + T[:3, 3]
    n = samples.normals[i] / np.linalg.norm(samples.normals[i])
    assert np.allclose(contact, samples.points[i] + hand.meta.palm.standoff * n, atol=1e-9)
    assert np.allclose(T[:3, :3] @ hand.palm_approach.numpy(), -n, atol=1e-9)
