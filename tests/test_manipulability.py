"""Weighted directional manipulability against closed forms and pinocchio Jacobians."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
import torch

from pipeline.config import PROJECT_ROOT
from stages.hand_model import HandModel
from stages.manipulability import directional_manipulability, joint_limit_weights
from stages.reach import FingerChain


def planar_jacobian(l1: float, l2: float, q1: float, q2: float) -> np.ndarray:
    s1, c1, s12, c12 = math.sin(q1), math.cos(q1), math.sin(q1 + q2), math.cos(q1 + q2)
    return np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12], [0.0, 0.0]])


def closed_form_score(J2: np.ndarray, t2: np.ndarray) -> float:
    """sum |t . v_i| lambda_i for a 2x2 symmetric J J^T, eigenpairs by the quadratic formula."""
    M = J2 @ J2.T
    a, b, c = M[0, 0], M[0, 1], M[1, 1]
    disc = math.sqrt((a - c) ** 2 + 4 * b * b)
    total = 0.0
    for lam in ((a + c + disc) / 2, (a + c - disc) / 2):
        v = np.array([b, lam - a]) if abs(b) > 1e-15 else (np.array([1.0, 0.0]) if abs(lam - a) < 1e-15 else np.array([0.0, 1.0]))
        v = v / np.linalg.norm(v)
        total += abs(float(t2 @ v)) * lam
    return total


def test_planar_two_link_closed_form() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        l1, l2 = rng.uniform(0.02, 0.06, size=2)
        q1, q2 = rng.uniform(-1.5, 1.5, size=2)
        ang = rng.uniform(0, 2 * math.pi)
        t2 = np.array([math.cos(ang), math.sin(ang)])
        J = planar_jacobian(l1, l2, q1, q2)
        ours = directional_manipulability(torch.tensor(J), torch.tensor([*t2, 0.0])).item()
        assert ours == pytest.approx(closed_form_score(J[:2], t2), rel=1e-9, abs=1e-15)
        # A direction out of the finger's plane cannot be moved along: score 0.
        assert directional_manipulability(torch.tensor(J), torch.tensor([0.0, 0.0, 1.0])).item() == pytest.approx(0.0, abs=1e-15)


def test_joint_limit_weighting_closed_form() -> None:
    lo, hi = np.array([-0.3, 0.0]), np.array([0.5, 1.6])
    q = np.array([0.1, 1.2])
    grad = (hi - lo) ** 2 * (2 * q - hi - lo) / (4 * (hi - q) ** 2 * (q - lo) ** 2)
    w = joint_limit_weights(torch.tensor(q), torch.tensor(lo), torch.tensor(hi)).numpy()
    np.testing.assert_allclose(w, 1 + np.abs(grad), rtol=1e-12)
    J = planar_jacobian(0.045, 0.05, 0.3, 0.7)
    t = np.array([0.6, 0.8, 0.0])
    weighted = directional_manipulability(torch.tensor(J), torch.tensor(t), torch.tensor(q), torch.tensor(lo), torch.tensor(hi))
    Jw = J / np.sqrt(1 + np.abs(grad))
    assert weighted.item() == pytest.approx(closed_form_score(Jw[:2], t[:2]), rel=1e-9)


def test_weight_grows_toward_a_limit() -> None:
    lo, hi = torch.tensor([0.0], dtype=torch.float64), torch.tensor([1.5], dtype=torch.float64)
    q = torch.linspace(0.75, 1.499, 200, dtype=torch.float64).unsqueeze(-1)
    w = joint_limit_weights(q, lo, hi).squeeze(-1)
    assert w[0].item() == pytest.approx(1.0)  # mid-range: gradient of H is zero
    assert torch.all(w[1:] > w[:-1]) and w[-1] > 1e3
    down = joint_limit_weights(torch.linspace(0.75, 0.001, 200, dtype=torch.float64).unsqueeze(-1), lo, hi).squeeze(-1)
    assert torch.all(down[1:] > down[:-1])


@pytest.mark.parametrize(("hand_dir", "finger"), [("shadow_lite", "ff"), ("shadow_lite", "th"), ("barrett", "f1")])
def test_score_with_pinocchio_jacobians(hand_dir: str, finger: str) -> None:
    hand = HandModel.load(PROJECT_ROOT / f"data/hands/{hand_dir}/grasp.yaml")
    chain = FingerChain(hand, finger)
    model = pin.buildModelFromMJCF(str(hand.meta.model_path))
    data = model.createData()
    rng = np.random.default_rng(1)
    for _ in range(10):
        a = torch.tensor(rng.uniform(chain.lower.numpy(), chain.upper.numpy()))
        t = torch.tensor(rng.normal(size=3))
        t = t / torch.linalg.norm(t)
        J_ours = chain.pad(a).J_pos
        ours = directional_manipulability(J_ours, t, a, chain.lower, chain.upper)
        # Independent Jacobian: pinocchio at the pad point, then the coupling to DOF.
        q = chain.joint_values(a).numpy()
        qp = np.zeros(model.nq)
        for j, n in enumerate(hand.joint_names):
            qp[model.joints[model.getJointId(n)].idx_q] = q[j]
        pin.computeJointJacobians(model, data, qp)
        pin.updateFramePlacements(model, data)
        body = hand.tree.body_names[chain.pad_body]
        fid = model.getFrameId(body, pin.FrameType.BODY)
        J6 = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        pad = data.oMf[fid].act(chain.pad_point.numpy())
        r = pad - data.oMf[fid].translation
        skew = np.array([[0, -r[2], r[1]], [r[2], 0, -r[0]], [-r[1], r[0], 0]])
        J_pad = J6[:3] - skew @ J6[3:]
        cols = [model.joints[model.getJointId(hand.joint_names[j])].idx_v for j in chain.joints]
        J_ref = torch.tensor(J_pad[:, cols]) @ chain.coupling
        ref = directional_manipulability(J_ref, t, a, chain.lower, chain.upper)
        assert ours.item() == pytest.approx(ref.item(), rel=1e-6)
