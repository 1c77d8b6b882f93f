"""The execute stage's planning and the robot server's command line, without a robot (stages/execute.py,
stages/execution_plan.py, hardware/robot.py). Phase targets are checked against the hand's forward kinematics (an independent
computation of where the pad and palm go), not against the planner's own formulas."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
import torch
from conftest import mujoco_finger_overlap
from scipy.spatial.transform import Rotation

from hardware import robot
from pipeline.config import compose
from stages import execute, execution_plan
from stages.errors import ConfigError
from stages.hand_model import HandModel

EXECUTE_CFG = {
    "grasp": None, "start_twin": True, "twin_overrides": [], "approach_motion": "linear", "pre_grasp_offset": 0.05,
    "open_margin": 1.0, "squeeze": 0.4, "lift_height": 0.1, "press_travel": 0.02, "joint_speed": 1.5,
    "joint_acceleration": 15.0, "wrist_speed": 0.25, "wrist_angular_speed": 1.0, "wrist_acceleration": 1.0,
    "wrist_angular_acceleration": 6.0, "joint_tolerance": 0.05, "wrist_tolerance": 0.01, "wrist_angle_tolerance": 0.05,
    "settle_speed": 0.1, "ack_timeout": 1.0, "goal_margin": 1.5, "link_timeout": 0.5, "heartbeat_period": 0.05,
    "press_force": 1.0,
}


def test_params_from_config() -> None:
    p = execute.ExecuteParams.from_config(EXECUTE_CFG)
    assert p == execute.ExecuteParams()
    for key, bad in (("lift_height", -1.0), ("grasp", -2), ("start_twin", "yes"), ("approach_motion", "fast")):
        with pytest.raises(ConfigError, match=f"execute.{key}"):
            execute.ExecuteParams.from_config({**EXECUTE_CFG, key: bad})
    with pytest.raises(ConfigError, match="unknown key 'speed'"):
        execute.ExecuteParams.from_config({**EXECUTE_CFG, "speed": 1.0})


def test_phases_against_forward_kinematics() -> None:
    hand = HandModel.load(compose(["+hand=shadow"])["hand"]["metadata"])
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
    a = hand.eigen_origin.numpy().clip(hand.a_lower.numpy(), hand.a_upper.numpy())
    q = hand.joints_from_dofs(t(a)).numpy()
    T_object_palm = np.eye(4)
    T_object_palm[:3, :3] = Rotation.from_euler("xyz", [0.4, -0.3, 1.0]).as_matrix()
    T_object_palm[:3, 3] = [0.02, -0.05, 0.1]
    T_world_object = np.eye(4)
    T_world_object[:3, :3] = Rotation.from_euler("z", 0.7).as_matrix()
    T_world_object[:3, 3] = [0.1, 0.2, 0.0]
    T_grasp = T_world_object @ T_object_palm
    f = hand.finger_index("ff")
    pad = lambda qq: hand.pads(t(qq), t(T_grasp)).position[f].numpy()  # noqa: E731
    # The function direction: where flexing the proximal joint moves the pad (finite difference), object frame.
    j3 = hand.joint_names.index("FFJ3")
    dq = np.zeros(hand.n_joints)
    dq[j3] = 1e-6
    t_world = (pad(q + dq) - pad(q)) / np.linalg.norm(pad(q + dq) - pad(q))
    tdir = T_world_object[:3, :3].T @ t_world
    params = execute.ExecuteParams()
    plan = execution_plan.plan_execution(hand, T_object_palm, q, "ff", tdir, T_world_object, np.eye(4), q, params)
    ph = {p.name: p for p in plan.phases}
    assert [p.name for p in plan.phases] == list(execution_plan.PHASES)
    assert np.allclose(ph["approach"].T_world_palm, T_grasp)
    approach = T_grasp[:3, :3] @ hand.palm_approach.numpy()
    assert np.allclose(ph["pregrasp"].T_world_palm[:3, 3], T_grasp[:3, 3] - 0.05 * approach)
    assert np.allclose(ph["lift"].T_world_palm[:3, 3] - T_grasp[:3, 3], [0.0, 0.0, 0.1])
    assert ph["pregrasp"].motion == "free" and ph["approach"].motion == "linear"
    # Every target within the joint limits (the server rejects anything else).
    lo, hi = hand.q_lower.numpy(), hand.q_upper.numpy()
    for p in plan.phases:
        if p.q is not None:
            assert np.all(p.q >= lo - 1e-9) and np.all(p.q <= hi + 1e-9), p.name
    # Actuate moves only the functional finger's joints, and its pad along t (world), by about press_travel.
    moved = np.abs(ph["actuate"].q - ph["close"].q) > 1e-12
    ff_joints = set(hand.finger_joints["ff"])
    assert moved.any() and set(np.nonzero(moved)[0]) <= ff_joints
    d = pad(ph["actuate"].q) - pad(ph["close"].q)
    assert d @ t_world / np.linalg.norm(d) > 0.95
    # Of which press_travel reaches the part (the plan without a press force), and the rest makes the hand's own
    # MuJoCo servos push the pad along t with PRESS_FORCE_MARGIN x press_force once it is blocked there.
    free_plan = execution_plan.plan_execution(hand, T_object_palm, q, "ff", tdir, T_world_object, np.eye(4), q,
                                       dataclasses.replace(params, press_force=0.0))
    q_reach = free_plan.phases[execution_plan.PHASES.index("actuate")].q
    d_reach = pad(q_reach) - pad(ph["close"].q)
    assert d_reach @ t_world / np.linalg.norm(d_reach) > 0.95
    assert np.linalg.norm(d_reach) == pytest.approx(0.02, rel=0.25)
    model = hand.mj_model
    data = mujoco.MjData(model)
    adr = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in hand.joint_names]
    data.qpos[adr] = ph["actuate"].q
    mujoco.mj_fwdPosition(model, data)
    data.ctrl[:] = data.actuator_length  # the servos' setpoints: the actuate target
    data.qpos[adr] = q_reach  # the pad blocked where it reached the part
    data.qvel[:] = 0.0
    mujoco.mj_fwdPosition(model, data)
    mujoco.mj_fwdActuation(model, data)
    dof = [model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)] for n in hand.joint_names]
    C = hand.coupling.numpy()
    own = hand.own_dofs("ff")
    Q = C[:, own].T @ data.qfrc_actuator[dof]  # generalised forces on the finger's own DOF, at the blocked pose
    chain = hand.finger_joints["ff"]
    J = hand.finger_jacobian(t(q_reach), "ff", t(T_grasp)).numpy() @ C[chain][:, own]
    F = np.linalg.lstsq(J.T, Q, rcond=None)[0]  # the pad force the servos' torques balance (Q = J^T F)
    assert F @ t_world == pytest.approx(execution_plan.PRESS_FORCE_MARGIN * params.press_force, rel=0.1)
    # Close: the holding fingers close (their contacts move along the outward normals), the functional one stays.
    assert np.allclose(ph["close"].q[sorted(ff_joints)], q[sorted(ff_joints)])
    c0 = hand.contacts(t(ph["preshape"].q), t(T_grasp))
    c1 = hand.contacts(t(ph["close"].q), t(T_grasp))
    holding = hand.contact_finger.numpy() >= 0
    holding &= hand.contact_finger.numpy() != f
    along = np.einsum("kx,kx->k", (c1.position - c0.position).numpy(), c0.normal.numpy())[holding]
    assert along.sum() > 0


def test_robot_command_line_errors_are_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    for argv, words in (
        (["+hand=nope"], "unknown hand 'nope'"),
        (["+hand=shadow", "driver=ros"], "driver = 'ros'"),
        (["+hand=shadow", "driver=sim"], "give +object=<name>"),
        (["+hand=shadow", "+object=drill", "safety.watchdog=-1"], "safety.watchdog"),
        (["+hand=shadow", "+object=drill"], "hardware.credentials = null"),
        (["+hand=shadow", "+object=drill", "hardware.endpoint=tcp/10.0.0.5:7447"], "not on the loopback"),
        (["--bogus"], "unknown option '--bogus'"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            robot.main(argv)
        err = capsys.readouterr().err.strip()
        assert exit_info.value.code == 2 and err.startswith("error: ") and "\n" not in err and words in err, (argv, err)
    robot.main(["--help"])
    assert "python -m hardware.robot +hand=<name>" in capsys.readouterr().out


def test_the_open_hand_spreads_holding_fingers_apart_where_straight_ones_would_cross(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A drill grasp of the plan stage (Shadow Hand Lite, fingers apart at the plan by MuJoCo's contacts): opened
    1 rad at the plan's spreads, two holding fingers cross (the twin's pre-grasp then stalls: a finger stopped on
    another never reaches its target); the stage's open hand and preshape move the holding spreads toward rest
    until no two fingers touch, keep the functional finger's joints as planned in the preshape and open every
    closing DOF as before."""
    hand = HandModel.load(compose(["+object=drill", "+hand=shadow"])["hand"]["metadata"])
    q = np.array([-0.349, 0.82086, 0.12781, 0.12781, 0.04278, 0.7608, 0.69967, 0.69967, 0.14261, 0.97204, 0.75717,
                  0.75717, -1.047, 0.0, 0.698, 1.571])
    assert mujoco_finger_overlap(hand, q) == 0.0
    q_open, q_pre = execution_plan.preshape_joints(hand, q, "ff", 1.0)
    with monkeypatch.context() as m:
        m.setattr(execution_plan, "SPREAD_BLENDS", (0.0,))
        q_open_as_planned, _ = execution_plan.preshape_joints(hand, q, "ff", 1.0)
    assert mujoco_finger_overlap(hand, q_open_as_planned) > 0.001
    assert mujoco_finger_overlap(hand, q_open) == 0.0 and mujoco_finger_overlap(hand, q_pre) == 0.0
    assert execution_plan.finger_clearance(hand, q_open) >= execution_plan.FINGER_CLEARANCE
    spreads = [hand.joint_names.index(j) for j in ("MFJ4", "RFJ4")]
    assert (np.abs(q_open[spreads]) < np.abs(q[spreads])).all()
    ff = hand.finger_joints["ff"]
    np.testing.assert_allclose(q_pre[ff], q[ff], rtol=0, atol=1e-12)
    flexion = [hand.joint_names.index(j) for j in ("MFJ3", "RFJ3", "FFJ3")]
    np.testing.assert_allclose(q_open[flexion], np.maximum(q[flexion] - 1.0, -0.262), atol=1e-9)
    # The clearance is MuJoCo's: where two fingers cross, minus the depth its contacts report.
    assert execution_plan.finger_clearance(hand, q_open_as_planned) == pytest.approx(
        -mujoco_finger_overlap(hand, q_open_as_planned), abs=1e-6)
