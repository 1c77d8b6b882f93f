"""HandModel: couplings, eigengrasps, derived contacts and spheres, any MJCF/URDF hand, metadata errors."""

from __future__ import annotations

import textwrap
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest
import torch
import trimesh

from pipeline.config import PROJECT_ROOT
from stages.errors import HandSpecError
from stages.hand_model import HandModel
from stages.kinematics import quat_to_matrix_np

SHADOW = PROJECT_ROOT / "data/hands/shadow_lite/grasp.yaml"
BARRETT = PROJECT_ROOT / "data/hands/barrett/grasp.yaml"


@pytest.fixture(scope="module")
def shadow() -> HandModel:
    return HandModel.load(SHADOW)


@pytest.fixture(scope="module")
def barrett() -> HandModel:
    return HandModel.load(BARRETT)


def test_shadow_lite_structure(shadow: HandModel) -> None:
    # Thumb, first, middle, ring; 16 joints (no THJ3, no little finger, no wrist), 13 actuated DOF.
    assert shadow.finger_names == ["ff", "mf", "rf", "th"]
    assert shadow.n_joints == 16 and shadow.n_dof == 13
    assert "THJ3" not in shadow.joint_names and not any(j.startswith(("LF", "WR")) for j in shadow.joint_names)
    # J0 = J1 + J2 split 1:1, so the DOF range is 0..pi.
    k = shadow.dof_names.index("FFJ0")
    assert shadow.a_lower[k] == pytest.approx(0.0) and shadow.a_upper[k] == pytest.approx(3.142)
    # GraspIt-like counts: 4 palm + 3 per finger + 2 on the thumb + 4 pads.
    assert len(shadow.contact_body) == 4 + 9 + 2 + 4


def test_barrett_couplings(barrett: HandModel) -> None:
    assert barrett.dof_names == ["spread", "f1", "f2", "f3"]
    a = torch.tensor([0.7, 1.2, 0.3, 2.1], dtype=torch.float64)
    q = dict(zip(barrett.joint_names, barrett.joints_from_dofs(a).tolist(), strict=True))
    assert q["f1_spread"] == pytest.approx(0.7) and q["f2_spread"] == pytest.approx(0.7)
    assert q["f3_outer"] == pytest.approx(2.1 / 3, rel=1e-5)
    assert barrett.a_upper[1] == pytest.approx(2.44)
    # 19 virtual contacts as in GraspIt's Barrett model.
    assert len(barrett.contact_body) == 19
    assert len(barrett.eigen_names) == 2


def test_coupling_matches_mujoco_equalities(barrett: HandModel) -> None:
    """Joint values from the coupling satisfy the MJCF's equality constraints (an independent statement)."""
    m = barrett.mj_model
    a = torch.tensor([1.0, 1.5, 0.4, 2.0], dtype=torch.float64)
    q = barrett.joints_from_dofs(a).numpy()
    for e in range(m.neq):
        j1, j2 = int(m.eq_obj1id[e]), int(m.eq_obj2id[e])
        poly = m.eq_data[e, :5]
        x = q[j2]
        assert q[j1] == pytest.approx(poly[0] + poly[1] * x + poly[2] * x**2, abs=1e-5)


@pytest.mark.parametrize("path", [SHADOW, BARRETT])
def test_eigengrasp_round_trip(path: Path) -> None:
    hand = HandModel.load(path)
    rng = np.random.default_rng(0)
    # Amplitudes small enough that no DOF hits a limit: the map is affine and its inverse exact.
    e = torch.tensor(rng.uniform(-0.05, 0.05, size=(10, len(hand.eigen_names))))
    a = hand.dofs_from_eigen(e)
    torch.testing.assert_close(hand.eigen_from_dofs(a), e)
    # Each basis vector has unit length (GraspIt normalises them).
    torch.testing.assert_close(torch.linalg.norm(hand.eigen_basis, dim=1), torch.ones(len(hand.eigen_names), dtype=torch.float64))
    # Large amplitudes are clamped to DOF limits.
    big = hand.dofs_from_eigen(torch.full((len(hand.eigen_names),), 50.0, dtype=torch.float64))
    assert torch.all(big <= hand.a_upper + 1e-12) and torch.all(big >= hand.a_lower - 1e-12)
    # DOF -> joints -> DOF round trip.
    a = torch.tensor(rng.uniform(hand.a_lower.numpy(), hand.a_upper.numpy(), size=(5, hand.n_dof)))
    torch.testing.assert_close(hand.dofs_from_joints(hand.joints_from_dofs(a)), a)


def _primitive_distance(gtype: int, size: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Closed-form signed distance of geom-frame points ``x`` (k, 3) to a MuJoCo primitive."""
    if gtype == mujoco.mjtGeom.mjGEOM_SPHERE:
        return np.linalg.norm(x, axis=1) - size[0]
    if gtype == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z = np.clip(x[:, 2], -size[1], size[1])
        return np.linalg.norm(x - np.stack([0 * z, 0 * z, z], 1), axis=1) - size[0]
    if gtype == mujoco.mjtGeom.mjGEOM_CYLINDER:
        d = np.stack([np.hypot(x[:, 0], x[:, 1]) - size[0], np.abs(x[:, 2]) - size[1]], 1)
        return np.minimum(d.max(1), 0) + np.linalg.norm(np.maximum(d, 0), axis=1)
    if gtype == mujoco.mjtGeom.mjGEOM_BOX:
        q = np.abs(x) - size[:3]
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    raise AssertionError(gtype)


def _geom_frame(m: mujoco.MjModel, g: int, x_body: np.ndarray) -> np.ndarray:
    R = quat_to_matrix_np(m.geom_quat[g])
    return (x_body - m.geom_pos[g]) @ R


@pytest.mark.parametrize("path", [SHADOW, BARRETT])
def test_contacts_lie_on_geom_surfaces_facing_outward(path: Path) -> None:
    hand = HandModel.load(path)
    m = hand.mj_model
    derived = ~hand.contact_is_pad.numpy()
    for k in np.nonzero(derived)[0]:
        b = int(hand.contact_body[k])
        p = hand.contact_point[k].numpy()
        n = hand.contact_normal[k].numpy()
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
        dists = [abs(_primitive_distance(m.geom_type[g], m.geom_size[g], _geom_frame(m, g, p[None]))[0]) for g in geoms]
        g = geoms[int(np.argmin(dists))]
        assert min(dists) < 1e-9  # on the surface
        # The normal is the primitive's outward normal there (finite-difference gradient of the distance).
        eps = 1e-6
        grad = np.array([
            (_primitive_distance(m.geom_type[g], m.geom_size[g], _geom_frame(m, g, (p + eps * e)[None]))[0]
             - _primitive_distance(m.geom_type[g], m.geom_size[g], _geom_frame(m, g, (p - eps * e)[None]))[0]) / (2 * eps)
            for e in np.eye(3)
        ])
        np.testing.assert_allclose(n, grad / np.linalg.norm(grad), atol=1e-5)
        # And on the palmar side the metadata names.
        spec = next(c for c in hand.meta.contacts if c.body == hand.tree.body_names[b])
        assert float(n @ spec.normal) > 0.7


@pytest.mark.parametrize("path", [SHADOW, BARRETT])
def test_collision_spheres_fill_the_geoms(path: Path) -> None:
    hand = HandModel.load(path)
    m = hand.mj_model
    rng = np.random.default_rng(0)
    centers, radii, bodies = hand.sphere_center.numpy(), hand.sphere_radius.numpy(), hand.sphere_body.numpy()
    tested_box_points = 0
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        mine = bodies == b
        # Coverage: points of this geom's surface are within the documented error of the sphere union.
        gtype, size = int(m.geom_type[g]), m.geom_size[g]
        r_geom = size[0] if gtype != mujoco.mjtGeom.mjGEOM_BOX else np.min(size[:3])
        # Sample the surface by projecting random points onto it along the distance gradient.
        x = rng.normal(size=(400, 3)) * np.max(size[:3]) + 1e-3
        for _ in range(30):
            d = _primitive_distance(gtype, size, x)
            eps = 1e-7
            grad = np.stack([(_primitive_distance(gtype, size, x + eps * e) - d) / eps for e in np.eye(3)], 1)
            norm = np.linalg.norm(grad, axis=1, keepdims=True)
            x = x - d[:, None] * grad / np.where(norm > 0, norm, 1.0)
        x = x[np.abs(_primitive_distance(gtype, size, x)) < 1e-9]  # keep the converged projections
        assert len(x) > 300
        R = quat_to_matrix_np(m.geom_quat[g])
        x_body = x @ R.T + m.geom_pos[g]
        gap = (np.linalg.norm(x_body[:, None] - centers[mine][None], axis=2) - radii[mine][None]).min(1)
        rs = radii[mine].min()
        if gtype == mujoco.mjtGeom.mjGEOM_BOX:
            # Away from edges (rounded off with the sphere radius rs), within 13.2 % of rs.
            interior = np.sum(np.abs(x) < size[:3] - rs - 1e-9, axis=1) >= 2
        elif gtype == mujoco.mjtGeom.mjGEOM_CYLINDER and size[1] < 2 * size[0]:
            on_cap = np.isclose(np.abs(x[:, 2]), size[1], atol=1e-7)
            interior = np.where(on_cap, np.hypot(x[:, 0], x[:, 1]) < size[0] - rs, np.abs(x[:, 2]) < size[1] - rs)
        else:
            # Capsules: spacing r/2 along the axis, within sqrt(1 + 1/16) - 1 = 3.1 % of r.
            assert np.all(gap < 0.031 * r_geom + 1e-9)
            continue
        # sqrt(1 + (3/4)^2 / 2) - 1 = 13.2 %, the worst point over a grid cell's diagonal.
        assert np.all(gap[interior] < 0.132 * rs + 1e-9), (m.geom(g).name, gap[interior].max() / rs)
        tested_box_points += int(interior.sum())
    assert tested_box_points > 50
    # Every sphere lies inside one of its body's geoms.
    for s in range(len(radii)):
        b = bodies[s]
        geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
        inside = min(_primitive_distance(m.geom_type[g], m.geom_size[g], _geom_frame(m, g, centers[s][None]))[0] for g in geoms)
        assert inside <= -radii[s] + 1e-9


def test_contact_world_positions_match_mujoco(shadow: HandModel) -> None:
    m = shadow.mj_model
    d = mujoco.MjData(m)
    q = np.random.default_rng(3).uniform(shadow.q_lower.numpy(), shadow.q_upper.numpy())
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    world = shadow.contacts(torch.tensor(q))
    body = shadow.contact_body.numpy()
    expect = np.einsum("kij,kj->ki", d.xmat.reshape(-1, 3, 3)[body], shadow.contact_point.numpy()) + d.xpos[body]
    np.testing.assert_allclose(world.position.numpy(), expect, atol=1e-9)
    # Pads coincide with the MJCF's pad sites.
    pads = shadow.pads(torch.tensor(q)).position.numpy()
    for f, name in enumerate(shadow.finger_names):
        np.testing.assert_allclose(pads[f], d.site(f"{name}pad").xpos, atol=1e-9)


URDF = """\
<?xml version="1.0"?>
<robot name="two_finger">
  <mujoco><compiler fusestatic="false" discardvisual="true"/></mujoco>
  <link name="base">
    <inertial><mass value="0.5"/><inertia ixx="1e-3" iyy="1e-3" izz="1e-3" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 -0.01"/><geometry><box size="0.08 0.04 0.02"/></geometry></collision>
  </link>
  <link name="l_prox">
    <inertial><mass value="0.05"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.025"/><geometry><cylinder radius="0.008" length="0.05"/></geometry></collision>
  </link>
  <link name="l_dist">
    <inertial><mass value="0.03"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.02"/><geometry><cylinder radius="0.007" length="0.04"/></geometry></collision>
  </link>
  <link name="r_prox">
    <inertial><mass value="0.05"/><inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><origin xyz="0 0 0.025"/><geometry><cylinder radius="0.008" length="0.05"/></geometry></collision>
  </link>
  <joint name="l_j1" type="revolute"><parent link="base"/><child link="l_prox"/>
    <origin xyz="0.03 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1.0" upper="0.5" effort="1" velocity="1"/></joint>
  <joint name="l_j2" type="revolute"><parent link="l_prox"/><child link="l_dist"/>
    <origin xyz="0 0 0.05" rpy="0.1 0 0"/><axis xyz="0 1 0"/><limit lower="-1.2" upper="0.3" effort="1" velocity="1"/></joint>
  <joint name="r_j1" type="revolute"><parent link="base"/><child link="r_prox"/>
    <origin xyz="-0.03 0 0" rpy="0 0 0.2"/><axis xyz="0 -1 0"/><limit lower="-1.0" upper="0.5" effort="1" velocity="1"/></joint>
</robot>
"""

URDF_META = """\
name: two_finger
model: two_finger.urdf
palm: {body: base, point: [0, 0, 0], approach: [0, 0, 1]}
fingers:
  left: {joints: [l_j1, l_j2], pad: {body: l_dist, point: [-0.007, 0, 0.03], normal: [-1, 0, 0]}}
  right: {joints: [r_j1], pad: {body: r_prox, point: [0.008, 0, 0.04], normal: [1, 0, 0]}}
contacts:
  base: {normal: [0, 0, 1], count: 4}
  l_dist: {normal: [-1, 0, 0], count: 2}
  r_prox: {normal: [1, 0, 0], count: 2}
"""


def test_any_urdf_hand_loads_and_matches_pinocchio(tmp_path: Path) -> None:
    (tmp_path / "two_finger.urdf").write_text(URDF)
    (tmp_path / "grasp.yaml").write_text(URDF_META)
    hand = HandModel.load(tmp_path / "grasp.yaml")
    assert hand.n_joints == 3 and hand.n_dof == 3  # no dofs entry: one DOF per joint
    assert len(hand.contact_body) == 4 + 2 + 2 + 2
    model = pin.buildModelFromUrdf(str(tmp_path / "two_finger.urdf"))
    data = model.createData()
    q = np.random.default_rng(1).uniform(hand.q_lower.numpy(), hand.q_upper.numpy(), size=(5, 3))
    poses = hand.forward(torch.tensor(q))
    for i in range(5):
        qp = np.zeros(model.nq)
        for j, n in enumerate(hand.joint_names):
            qp[model.joints[model.getJointId(n)].idx_q] = q[i, j]
        pin.forwardKinematics(model, data, qp)
        pin.updateFramePlacements(model, data)
        for link in ("l_prox", "l_dist", "r_prox"):
            b = hand.tree.body_index(link)
            placement = data.oMf[model.getFrameId(link)]
            np.testing.assert_allclose(poses.p[i, b].numpy(), placement.translation, atol=1e-6)
            np.testing.assert_allclose(poses.R[i, b].numpy(), placement.rotation, atol=1e-6)
        J = hand.finger_jacobian(torch.tensor(q[i]), "left")
        assert J.shape == (3, 2)


def _meta_with(tmp_path: Path, replace: tuple[str, str]) -> Path:
    text = SHADOW.read_text().replace(*replace)
    assert text != SHADOW.read_text(), replace
    (tmp_path / "shadow_lite.xml").write_text((SHADOW.parent / "shadow_lite.xml").read_text())
    path = tmp_path / "grasp.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("replace", "needle"),
    [
        (("body: palm\n", "body: nopalm\n"), "nopalm"),
        (("[FFJ4, FFJ3, FFJ2, FFJ1]", "[FFJ4, FFJ3, FFJ2, XXJ1]"), "XXJ1"),
        (("approach: [0.0, -1.0, 0.0]", "approach: [0.0, 0.0, 0.0]"), "zero vector"),
        (("  THJ1: {THJ1: 1.0}\n", ""), "THJ1"),
        (("roles: {index: ff, thumb: th}", "roles: {index: ff, thumb: lf}"), "lf"),
        (("model: shadow_lite.xml", "model: missing.xml"), "missing.xml"),
        (("count: 4", "count: 0"), "count"),
        (("free_fingers: [th]", "free_fingers: [th, lf]"), "free_fingers: 'lf' is not a finger or role"),
        (("free_fingers: [th]", "free_fingers: th"), "free_fingers: 'th': expected a list"),
        (("free_fingers: [th]", "free_fingers: 0"), "free_fingers: 0: expected a list"),
    ],
)
def test_bad_metadata_gives_one_line_error(tmp_path: Path, replace: tuple[str, str], needle: str) -> None:
    path = _meta_with(tmp_path, replace)
    with pytest.raises(HandSpecError) as info:
        HandModel.load(path)
    msg = str(info.value)
    assert needle in msg and "\n" not in msg


def _hex_prism(r: float, h: float) -> str:
    """MJCF vertex text of a hexagonal prism (circumradius r, length h along z): its hull is the mesh."""
    a = np.arange(6) * np.pi / 3
    ring = np.stack([r * np.cos(a), r * np.sin(a)], 1)
    v = np.concatenate([np.c_[ring, np.zeros(6)], np.c_[ring, np.full(6, h)]])
    return " ".join(f"{x:.6f}" for x in v.ravel())


MESH_HAND = f"""\
<mujoco><asset>
  <mesh name="palm" vertex="-0.04 -0.02 -0.02 0.04 -0.02 -0.02 -0.04 0.02 -0.02 0.04 0.02 -0.02
                            -0.04 -0.02 0 0.04 -0.02 0 -0.04 0.02 0 0.04 0.02 0"/>
  <mesh name="prox" vertex="{_hex_prism(0.008, 0.05)}"/>
  <mesh name="dist" vertex="{_hex_prism(0.007, 0.04)}"/>
</asset>
<worldbody><body name="base"><geom type="mesh" mesh="palm"/>
  <body name="l_prox" pos="0.03 0 0"><joint name="l_j1" axis="0 1 0" range="-1 0.5"/><geom type="mesh" mesh="prox"/>
    <body name="l_dist" pos="0 0 0.05"><joint name="l_j2" axis="0 1 0" range="-1.2 0.3"/>
      <geom type="mesh" mesh="dist" euler="0 0 0.3"/></body>
  </body>
  <body name="r_prox" pos="-0.03 0 0"><joint name="r_j1" axis="0 -1 0" range="-1 0.5"/><geom type="mesh" mesh="prox"/></body>
</body></worldbody></mujoco>"""

# The URDF hand's metadata, for the same links as meshes (three contacts on the right link).
MESH_HAND_META = URDF_META.replace("name: two_finger\nmodel: two_finger.urdf", "name: meshy\nmodel: hand.xml").replace(
    "r_prox: {normal: [1, 0, 0], count: 2}", "r_prox: {normal: [1, 0, 0], count: 3}")


def _geom_mesh(m: mujoco.MjModel, g: int) -> trimesh.Trimesh:
    """Mesh geom ``g`` as MuJoCo compiled it (its vertices and faces, geom frame)."""
    k = int(m.geom_dataid[g])
    v = m.mesh_vert[m.mesh_vertadr[k] : m.mesh_vertadr[k] + m.mesh_vertnum[k]]
    f = m.mesh_face[m.mesh_faceadr[k] : m.mesh_faceadr[k] + m.mesh_facenum[k]]
    return trimesh.Trimesh(np.asarray(v, dtype=np.float64), np.asarray(f), process=False)


def test_mesh_collision_geoms_get_spheres_inside_and_contacts_on_their_palmar_side(tmp_path: Path) -> None:
    (tmp_path / "hand.xml").write_text(MESH_HAND)
    (tmp_path / "grasp.yaml").write_text(MESH_HAND_META)
    hand = HandModel.load(tmp_path / "grasp.yaml")
    m = hand.mj_model
    centers, radii, bodies = hand.sphere_center.numpy(), hand.sphere_radius.numpy(), hand.sphere_body.numpy()
    rng = np.random.default_rng(0)
    covered = 0
    for g in range(m.ngeom):
        b = int(m.geom_bodyid[g])
        mine = bodies == b
        assert 0 < mine.sum() < 120
        mesh = _geom_mesh(m, g)
        c = _geom_frame(m, g, centers[mine])
        r = radii[mine]
        assert np.ptp(r) == 0
        # Inside: every sphere at least its radius inside the mesh (trimesh's signed distance, positive inside).
        assert np.all(trimesh.proximity.signed_distance(mesh, c) >= r - 1e-9)
        # Covering: surface points where a ball of radius r fits inside the mesh touching them (not in the
        # edges and corners, which the spheres round off with their radius) are within 13.2 % of r of the
        # spheres' union, as on the box grids.
        x, face = trimesh.sample.sample_surface(mesh, 4000, seed=int(rng.integers(1 << 30)))
        fits = trimesh.proximity.signed_distance(mesh, x - r[0] * mesh.face_normals[face]) >= r[0] - 1e-9
        gap = (np.linalg.norm(x[fits][:, None] - c[None], axis=2) - r[None]).min(axis=1)
        assert gap.max(initial=0.0) <= 0.132 * r[0] + 1e-9, (m.geom(g).name, gap.max() / r[0])
        covered += int(fits.sum())
        # Along the links (hexagonal prisms along their body's z), the spheres' union holds the axis.
        if m.body(b).name != "base":
            length = 0.05 if m.body(b).name.endswith("prox") else 0.04
            axis = np.c_[np.zeros((50, 2)), np.linspace(r[0], length - r[0], 50)]
            assert np.all((np.linalg.norm(axis[:, None] - centers[mine][None], axis=2) - r[None]).min(axis=1) < 0)
    assert covered > 200
    # Contacts: on the mesh, facing the metadata's side within 30 degrees, the mesh's normal there, spread out.
    derived = ~hand.contact_is_pad.numpy()
    for spec in hand.meta.contacts:
        b = hand.tree.body_index(spec.body)
        (g,) = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
        mine = derived & (hand.contact_body.numpy() == b)
        assert mine.sum() == spec.count
        mesh = _geom_mesh(m, g)
        p = _geom_frame(m, g, hand.contact_point.numpy()[mine])
        R = quat_to_matrix_np(m.geom_quat[g])
        normal = hand.contact_normal.numpy()[mine] @ R  # geom frame
        closest, dist, tri = trimesh.proximity.closest_point(mesh, p)
        assert dist.max() < 1e-9
        np.testing.assert_allclose(normal, mesh.face_normals[tri], atol=1e-9)
        assert np.all(hand.contact_normal.numpy()[mine] @ spec.normal >= np.cos(np.radians(30)) - 1e-4)  # float32 vertices
        spread = np.linalg.norm(p[:, None] - p[None], axis=2)[np.triu_indices(len(p), 1)]
        assert spread.min() > 0.005


def test_urdf_hand_with_stl_collision_meshes(tmp_path: Path) -> None:
    # The URDF hand above with its links as STL files, as published hands come: spheres inside each file's mesh.
    shapes = {"base": trimesh.creation.box(extents=[0.08, 0.04, 0.02]),
              "prox": trimesh.creation.capsule(height=0.034, radius=0.008),
              "dist": trimesh.creation.capsule(height=0.026, radius=0.007)}
    for name, mesh in shapes.items():
        mesh.export(tmp_path / f"{name}.stl")
    urdf = URDF.replace('<box size="0.08 0.04 0.02"/>', '<mesh filename="base.stl"/>')
    urdf = urdf.replace('<cylinder radius="0.008" length="0.05"/>', '<mesh filename="prox.stl"/>')
    urdf = urdf.replace('<cylinder radius="0.007" length="0.04"/>', '<mesh filename="dist.stl"/>')
    assert urdf.count("<mesh filename") == 4
    (tmp_path / "two_finger.urdf").write_text(urdf)
    (tmp_path / "grasp.yaml").write_text(URDF_META)
    hand = HandModel.load(tmp_path / "grasp.yaml")
    offsets = {"base": (0, 0, -0.01), "l_prox": (0, 0, 0.025), "l_dist": (0, 0, 0.02), "r_prox": (0, 0, 0.025)}
    files = {"base": "base", "l_prox": "prox", "l_dist": "dist", "r_prox": "prox"}
    for link, offset in offsets.items():
        mine = hand.sphere_body.numpy() == hand.tree.body_index(link)
        assert mine.sum() > 0
        centres = hand.sphere_center.numpy()[mine] - np.asarray(offset)  # the file's frame
        depth = trimesh.proximity.signed_distance(shapes[files[link]], centres)
        assert np.all(depth >= hand.sphere_radius.numpy()[mine] - 1e-6)  # the STL stores float32 vertices


def test_mesh_collision_geom_spheres_yield_to_explicit_ones_and_a_flat_mesh_fails(tmp_path: Path) -> None:
    xml = textwrap.dedent("""\
        <mujoco><asset><mesh name="m" vertex="0 0 0 0.01 0 0 0 0.01 0 0 0 0.01"/></asset>
        <worldbody><body name="palm"><geom type="box" size="0.02 0.02 0.005"/>
        <body name="f"><joint name="j" axis="1 0 0" range="0 1"/><geom type="mesh" mesh="m"/></body>
        </body></worldbody></mujoco>""")
    (tmp_path / "h.xml").write_text(xml)
    meta = "name: h\nmodel: h.xml\npalm: {body: palm, point: [0,0,0.005], approach: [0,0,1]}\n" \
        "fingers: {f: {joints: [j], pad: {body: f, point: [0,0,0.01], normal: [0,-1,0]}}}\n"
    (tmp_path / "h.yaml").write_text(meta)
    hand = HandModel.load(tmp_path / "h.yaml")  # the tetrahedron gets spheres of its own
    f = hand.tree.body_index("f")
    tetra = trimesh.Trimesh([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]],
                            [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    mine = hand.sphere_body.numpy() == f
    assert mine.sum() > 0  # body frame = the vertices' frame: inside the tetrahedron by at least their radius
    depth = trimesh.proximity.signed_distance(tetra, hand.sphere_center.numpy()[mine])
    assert np.all(depth >= hand.sphere_radius.numpy()[mine] - 1e-9)
    (tmp_path / "h.yaml").write_text(meta + "collision_spheres: [{body: f, center: [0.003, 0.003, 0.003], radius: 0.002}]\n")
    hand = HandModel.load(tmp_path / "h.yaml")
    assert hand.sphere_radius.numpy()[hand.sphere_body.numpy() == f].tolist() == [0.002]
    # A flat mesh has no hull: MuJoCo refuses it, and the message says so in one line.
    (tmp_path / "h.xml").write_text(xml.replace("0 0 0 0.01 0 0 0 0.01 0 0 0 0.01", "0 0 0 0.01 0 0 0 0.01 0 0.01 0.01 0"))
    (tmp_path / "h.yaml").write_text(meta)
    with pytest.raises(HandSpecError, match="does not compile in MuJoCo: .*coplanar"):
        HandModel.load(tmp_path / "h.yaml")
