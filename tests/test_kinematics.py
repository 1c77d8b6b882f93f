"""Hand kinematics against MuJoCo (mj_kinematics, mj_jac) and pinocchio, for both hands."""

from __future__ import annotations

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import torch
from scipy.spatial.transform import Rotation

from pipeline.config import PROJECT_ROOT
from stages.hand_model import HandModel
from stages.kinematics import MATMUL_BATCH, axis_angle_matrix

HANDS = {
    "shadow_lite": PROJECT_ROOT / "data/hands/shadow_lite/grasp.yaml",
    "barrett": PROJECT_ROOT / "data/hands/barrett/grasp.yaml",
}
N_CONFIGS = 20


@pytest.fixture(scope="module", params=list(HANDS))
def hand(request: pytest.FixtureRequest) -> HandModel:
    return HandModel.load(HANDS[request.param])


def random_q(hand: HandModel, n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(hand.q_lower.numpy(), hand.q_upper.numpy(), size=(n, hand.n_joints))


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def test_axis_angle_matches_scipy() -> None:
    rng = np.random.default_rng(1)
    for _ in range(10):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = rng.uniform(-np.pi, np.pi)
        ref = Rotation.from_rotvec(axis * angle).as_matrix()
        ours = axis_angle_matrix(torch.tensor(axis), torch.tensor(angle, dtype=torch.float64)).numpy()
        np.testing.assert_allclose(ours, ref, atol=1e-12)


def test_forward_kinematics_matches_mujoco(hand: HandModel) -> None:
    m = hand.mj_model
    d = mujoco.MjData(m)
    q = random_q(hand, N_CONFIGS)
    poses = hand.forward(torch.tensor(q))
    assert poses.p.shape == (N_CONFIGS, m.nbody, 3)
    for i in range(N_CONFIGS):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(poses.p[i].numpy(), d.xpos, atol=1e-9)
        np.testing.assert_allclose(poses.R[i].numpy(), d.xmat.reshape(-1, 3, 3), atol=1e-9)
        np.testing.assert_allclose(poses.joint_anchors[i].numpy(), d.xanchor, atol=1e-9)
        np.testing.assert_allclose(poses.joint_axes[i].numpy(), d.xaxis, atol=1e-9)


def test_pad_jacobians_match_mujoco(hand: HandModel) -> None:
    m = hand.mj_model
    d = mujoco.MjData(m)
    q = random_q(hand, N_CONFIGS, seed=2)
    pads = hand.pads(torch.tensor(q)).position.numpy()
    for name in hand.finger_names:
        f = hand.finger_index(name)
        J = hand.finger_jacobian(torch.tensor(q), name).numpy()
        assert J.shape == (N_CONFIGS, 3, len(hand.finger_joints[name]))
        for i in range(N_CONFIGS):
            d.qpos[:] = q[i]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            jacp = np.zeros((3, m.nv))
            mujoco.mj_jac(m, d, jacp, None, pads[i, f], int(hand.pad_body[f]))
            np.testing.assert_allclose(J[i], jacp[:, hand.finger_joints[name]], atol=1e-9)
            # Columns of joints outside the chain are zero in MuJoCo: the chain is complete.
            others = [j for j in range(m.nv) if j not in hand.finger_joints[name]]
            np.testing.assert_allclose(jacp[:, others], 0.0, atol=1e-12)


def _pinocchio_model(hand: HandModel) -> tuple[pin.Model, np.ndarray]:
    """Pinocchio model of the same MJCF and the map from our joint order to pinocchio's q."""
    model = pin.buildModelFromMJCF(str(hand.meta.model_path))
    idx_q = np.array([model.joints[model.getJointId(n)].idx_q for n in hand.joint_names])
    assert model.nq == hand.n_joints
    return model, idx_q


def test_forward_kinematics_and_jacobian_match_pinocchio(hand: HandModel) -> None:
    model, idx_q = _pinocchio_model(hand)
    data = model.createData()
    q = random_q(hand, N_CONFIGS, seed=3)
    poses = hand.forward(torch.tensor(q))
    pads = hand.pads(torch.tensor(q)).position.numpy()
    for i in range(N_CONFIGS):
        qp = np.zeros(model.nq)
        qp[idx_q] = q[i]
        pin.forwardKinematics(model, data, qp)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, qp)
        for b, name in enumerate(hand.tree.body_names[1:], start=1):
            fid = model.getFrameId(name, pin.FrameType.BODY)
            placement = data.oMf[fid]
            np.testing.assert_allclose(poses.p[i, b].numpy(), placement.translation, atol=1e-6)
            np.testing.assert_allclose(poses.R[i, b].numpy(), placement.rotation, atol=1e-6)
        for name in hand.finger_names:
            f = hand.finger_index(name)
            body = hand.tree.body_names[int(hand.pad_body[f])]
            fid = model.getFrameId(body, pin.FrameType.BODY)
            J6 = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            origin = data.oMf[fid].translation
            J_pad = J6[:3] - skew(pads[i, f] - origin) @ J6[3:]
            cols = [model.joints[model.getJointId(hand.joint_names[j])].idx_v for j in hand.finger_joints[name]]
            ours = hand.finger_jacobian(torch.tensor(q[i]), name).numpy()
            np.testing.assert_allclose(ours, J_pad[:, cols], atol=1e-6)


def test_jacobian_matches_finite_differences(hand: HandModel) -> None:
    q0 = torch.tensor(random_q(hand, 1, seed=4)[0])
    eps = 1e-6
    for name in hand.finger_names:
        f = hand.finger_index(name)
        J = hand.finger_jacobian(q0, name).numpy()
        for c, j in enumerate(hand.finger_joints[name]):
            dq = torch.zeros_like(q0)
            dq[j] = eps
            fd = (hand.pads(q0 + dq).position[f] - hand.pads(q0 - dq).position[f]).numpy() / (2 * eps)
            np.testing.assert_allclose(J[:, c], fd, atol=1e-7)


def test_any_leading_batch_shape_and_world_pose(hand: HandModel) -> None:
    q = torch.tensor(random_q(hand, 6, seed=5)).reshape(2, 3, hand.n_joints)
    rng = np.random.default_rng(6)
    quat = rng.normal(size=4)
    quat /= np.linalg.norm(quat)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, quat)
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = torch.tensor(R.reshape(3, 3))
    T[:3, 3] = torch.tensor([0.1, -0.2, 0.3])
    base = hand.contacts(q)
    moved = hand.contacts(q, T_world_palm=T)
    assert base.position.shape == (2, 3, len(hand.contact_body), 3)
    expect = base.position @ T[:3, :3].T + T[:3, 3]
    torch.testing.assert_close(moved.position, expect)
    torch.testing.assert_close(moved.normal, base.normal @ T[:3, :3].T)
    # Batched results equal one-at-a-time results.
    single = hand.spheres(q[1, 2])
    torch.testing.assert_close(hand.spheres(q)[1, 2], single)


GENERAL_MJCF = """
<mujoco>
  <worldbody>
    <body name="base" pos="0.01 -0.02 0.03" quat="0.9 0.1 -0.2 0.3">
      <body name="a" pos="0.02 0 0.05" quat="0.8 0.3 0.1 0">
        <joint name="ja" type="hinge" pos="0.005 -0.003 0.01" axis="0.3 1 0.2" range="-1 1" ref="0.2"/>
        <geom type="capsule" size="0.01" fromto="0 0 0 0 0 0.04"/>
        <body name="b" pos="0 0.01 0.04">
          <joint name="jb" type="slide" axis="0 0.6 0.8" range="-0.02 0.02"/>
          <joint name="jc" type="hinge" pos="0 0 0.01" axis="1 0 0" range="-1 1"/>
          <geom type="sphere" size="0.01"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize("n", [3, MATMUL_BATCH + 1])
def test_both_hinge_paths_match_mujoco(hand: HandModel, n: int) -> None:
    """Small batches turn hinges by batched 3 x 3 products, larger ones by column turns: both are MuJoCo's."""
    m = hand.mj_model
    d = mujoco.MjData(m)
    q = random_q(hand, n, seed=3)
    poses = hand.forward(torch.tensor(q))
    body = m.nbody - 1
    R_body, p_body, _ = hand.tree.forward_body(torch.tensor(q), body)
    for i in range(0, n, max(1, n // 25)):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(poses.p[i].numpy(), d.xpos, atol=1e-9)
        np.testing.assert_allclose(poses.R[i].numpy(), d.xmat.reshape(-1, 3, 3), atol=1e-9)
        np.testing.assert_allclose(p_body[i].numpy(), d.xpos[body], atol=1e-9)
        np.testing.assert_allclose(R_body[i].numpy(), d.xmat[body].reshape(3, 3), atol=1e-9)


@pytest.mark.parametrize("n", [1, MATMUL_BATCH + 1])
def test_general_mjcf_batches_match_mujoco(n: int) -> None:
    """Off-axis hinges, anchors, a slide and a ref angle through both hinge paths (batch sizes)."""
    from stages.kinematics import KinematicTree

    m = mujoco.MjModel.from_xml_string(GENERAL_MJCF)
    d = mujoco.MjData(m)
    tree = KinematicTree(m)
    q = np.random.default_rng(8).uniform(m.jnt_range[:, 0], m.jnt_range[:, 1], size=(n, m.njnt))
    poses = tree.forward(torch.tensor(q))
    for i in range(0, n, max(1, n // 25)):
        d.qpos[:] = q[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(poses.p[i].numpy(), d.xpos, atol=1e-12)
        np.testing.assert_allclose(poses.R[i].numpy(), d.xmat.reshape(-1, 3, 3), atol=1e-12)


def test_general_mjcf_offsets_anchors_slides_and_refs_match_mujoco() -> None:
    """Rotated bodies, off-origin joint anchors, a slide joint, a ref angle and two joints on one body."""
    from stages.kinematics import KinematicTree

    m = mujoco.MjModel.from_xml_string(GENERAL_MJCF)
    d = mujoco.MjData(m)
    tree = KinematicTree(m)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.uniform(m.jnt_range[:, 0], m.jnt_range[:, 1])
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        poses = tree.forward(torch.tensor(q))
        np.testing.assert_allclose(poses.p.numpy(), d.xpos, atol=1e-12)
        np.testing.assert_allclose(poses.R.numpy(), d.xmat.reshape(-1, 3, 3), atol=1e-12)
        R, p, _ = tree.forward_body(torch.tensor(q), m.nbody - 1)
        np.testing.assert_allclose(p.numpy(), d.xpos[-1], atol=1e-12)
        np.testing.assert_allclose(R.numpy(), d.xmat[-1].reshape(3, 3), atol=1e-12)
        point = d.xpos[-1] + d.xmat[-1].reshape(3, 3) @ np.array([0.0, 0.01, 0.0])
        jacp = np.zeros((3, m.nv))
        mujoco.mj_jac(m, d, jacp, None, point, m.nbody - 1)
        J = tree.point_jacobian(poses, m.nbody - 1, torch.tensor(point))
        np.testing.assert_allclose(J.numpy(), jacp, atol=1e-12)
