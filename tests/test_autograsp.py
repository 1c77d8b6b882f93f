"""Auto-grasp: fingers close until they touch (checked against the exact mesh distance) or reach their limits."""

from __future__ import annotations

import math
from functools import cache

import numpy as np
import pytest
import torch
import trimesh
from conftest import hand_of, mujoco_finger_overlap

from stages.autograsp import AutoGraspResult, close_fingers, closing_dofs, finger_sphere_masks
from stages.errors import HandSpecError
from stages.hand_model import HandModel
from stages.object_geometry import SDFGrid, compute_sdf_grid, sdf_grid_spec, signed_distance

SPACING = 0.0015  # SDF grid cell, metres
TOUCH = 0.0002


@cache
def grid_of(mesh: trimesh.Trimesh) -> SDFGrid:
    spec = sdf_grid_spec(mesh, SPACING, 0.02)
    return SDFGrid(compute_sdf_grid(mesh, spec), spec.origin, spec.spacing)


def grid_error_bound(hand: HandModel) -> float:
    """Bound on (grid - exact) signed distance at the centre x of a sphere whose grid gap is >= -TOUCH.

    For a convex object the signed distance f is convex, so its trilinear interpolant I over a cell
    satisfies I >= f (Jensen; the interpolant reproduces affine functions): the grid never
    under-estimates clearance. Outside the object f is C^{1,1} with Hessian <= 1/delta at distance
    delta, so I(x) - f(x) = sum_i w_i R_i with Taylor remainders R_i <= |c_i - x|^2 / (2 delta_min), and
    sum_i w_i |c_i - x|^2 = h^2 sum_axes t(1 - t) <= 3 h^2 / 4: I - f <= 3 h^2 / (8 delta_min). Here
    delta_min bounds the distance of the cell around x from the object: f(x) >= I(x) - sqrt(3) h / 2
    (1-Lipschitz f, Jensen again) >= r - TOUCH - sqrt(3) h / 2, and the cell reaches sqrt(3) h farther.
    The grid stores float32 values: 1e-7 m covers their rounding.
    """
    h = SPACING
    delta_min = float(hand.sphere_radius.min()) - TOUCH - 1.5 * math.sqrt(3) * h
    assert delta_min > 0
    return 3 * h * h / (8 * delta_min) + 1e-7


def pose(R: np.ndarray, p: np.ndarray) -> torch.Tensor:
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3], T[:3, 3] = torch.as_tensor(R), torch.as_tensor(p)
    return T


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def barrett_box():
    """A 12 x 4 x 6 cm box above the Barrett palm (its knuckles 2 mm below it), in four placements.

    The outer links hook over the box's top edges: contacts and the grid's error sit at edges.
    """
    box = trimesh.creation.box([0.12, 0.04, 0.06])
    hand = hand_of("barrett")
    T = torch.stack([
        pose(np.eye(3), [0.0, 0.0, -0.038]),
        pose(np.eye(3), [0.02, 0.0, -0.038]),
        pose(np.eye(3), [0.0, 0.006, -0.038]),
        pose(rot_z(0.3), [0.0, -0.004, -0.040]),
    ])
    q = torch.zeros(len(T), hand.n_joints, dtype=torch.float64)
    spread = [hand.joint_names.index("f1_spread"), hand.joint_names.index("f2_spread")]
    q[:, spread] = torch.tensor([0.0, 0.0, 0.2, 0.1], dtype=torch.float64)[:, None]
    return hand, box, grid_of(box), q, T


@pytest.fixture(scope="module")
def barrett_cylinder():
    """A cylinder of radius 3 cm lying across the Barrett palm (axis along the palm's x), in three placements."""
    cyl = trimesh.creation.cylinder(radius=0.03, height=0.14, sections=48)
    hand = hand_of("barrett")
    R_palm_obj = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])  # object z along palm x
    T = torch.stack([
        torch.linalg.inv(pose(rot_z(angle) @ R_palm_obj, centre))
        for centre, angle in (([0.0, 0.0, 0.052], 0.0), ([0.01, 0.005, 0.054], 0.0), ([0.0, -0.002, 0.056], 0.15))
    ])
    q = torch.zeros(len(T), hand.n_joints, dtype=torch.float64)
    q[2, [hand.joint_names.index("f1_spread"), hand.joint_names.index("f2_spread")]] = 0.2
    return hand, cyl, grid_of(cyl), q, T


@pytest.fixture(scope="module")
def shadow_cylinder():
    """A 10 cm long cylinder of radius 2.5 cm across the Shadow palm (axis along the palm's x), 4 mm off it."""
    cyl = trimesh.creation.cylinder(radius=0.025, height=0.10, sections=48)
    hand = hand_of("shadow")
    # Palm frame: the cylinder's axis (object z) along palm x, its centre in front of the palm face.
    R_palm_obj = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    T_palm_obj = pose(R_palm_obj, [0.01, -0.0085 - 0.004 - 0.025, 0.10])
    T = torch.linalg.inv(T_palm_obj).repeat(3, 1, 1)
    T[1, :3, 3] += torch.tensor([0.0, 0.004, 0.0])  # 4 mm along the object's y
    T[2, :3, 3] += torch.tensor([0.01, 0.0, 0.0])
    q = torch.zeros(3, hand.n_joints, dtype=torch.float64)
    q[:, hand.joint_names.index("THJ4")] = 0.6  # thumb across the palm, clear of the cylinder
    return hand, cyl, grid_of(cyl), q, T


def finger_gaps(hand: HandModel, q: torch.Tensor, T: torch.Tensor, mesh: trimesh.Trimesh, sdf: SDFGrid):
    """Per-finger smallest (grid, exact mesh) distance minus radius over the spheres closing moves, (B, F) each."""
    masks = finger_sphere_masks(hand, closing_dofs(hand))
    centers = hand.spheres(q, T)
    grid = sdf(centers)[0] - hand.sphere_radius
    exact = torch.as_tensor(signed_distance(mesh, centers.reshape(-1, 3).numpy()).reshape(grid.shape)) - hand.sphere_radius
    pick = lambda g: torch.where(masks[None], g[:, None, :], torch.inf).amin(-1)
    return pick(grid), pick(exact)


def closing_limits(hand: HandModel) -> dict[str, list[tuple[int, float]]]:
    return {
        name: [(c.dof, float(hand.a_upper[c.dof] if c.direction > 0 else hand.a_lower[c.dof])) for c in dofs]
        for name, dofs in closing_dofs(hand).items()
    }


def check_closed(hand, mesh, sdf, q, T, result: AutoGraspResult, keep=()) -> None:
    """Every closed finger touches (grid and exact distance) or is at its limits; nothing else moved."""
    bound = grid_error_bound(hand)
    g0, _ = finger_gaps(hand, q, T, mesh, sdf)
    assert bool((g0 > TOUCH).all()), "test set-up: a finger already touches before closing"
    grid, exact = finger_gaps(hand, result.q, T, mesh, sdf)
    a = hand.dofs_from_joints(result.q)
    a_in = hand.dofs_from_joints(q)
    assert bool((grid >= exact - 1e-7).all())  # convex object: the grid never under-estimates clearance
    limits = closing_limits(hand)
    for f, name in enumerate(hand.finger_names):
        dofs = [d for d, _ in limits[name]]
        at_limit = torch.stack([torch.isclose(a[:, d], torch.tensor(lim, dtype=a.dtype)) for d, lim in limits[name]]).all(0)
        if name in keep:
            assert torch.equal(result.q[:, hand.finger_joints[name]], q[:, hand.finger_joints[name]])
            assert not bool(result.touched[:, f].any())
            continue
        touched = result.touched[:, f]
        assert bool((touched | at_limit).all()), f"{name} neither touches nor is at its limits"
        assert bool((grid[:, f] >= -TOUCH).all()), f"{name} penetrates the SDF beyond touch"
        assert bool((exact[:, f] >= -TOUCH - bound).all()), f"{name} penetrates the mesh beyond touch + grid error"
        assert bool((grid[touched, f] <= TOUCH).all()) and bool((exact[touched, f] <= TOUCH).all())
        assert bool((a[:, dofs] >= a_in[:, dofs] - 1e-12).all()), f"{name} opened"
    # DOF that do not close (spread, abduction, thumb rotation) keep their values.
    closing = {d for dofs in limits.values() for d, _ in dofs}
    others = [d for d in range(hand.n_dof) if d not in closing]
    torch.testing.assert_close(a[:, others], a_in[:, others], rtol=0, atol=1e-12)


def distance_to_sharp_edges(mesh: trimesh.Trimesh, points: np.ndarray, angle: float = 0.5) -> np.ndarray:
    """Distance (N,) of ``points`` to the mesh edges whose faces meet at more than ``angle`` rad."""
    edges = mesh.vertices[mesh.face_adjacency_edges[mesh.face_adjacency_angles > angle]]  # (E, 2, 3)
    a, ab = edges[None, :, 0], edges[None, :, 1] - edges[None, :, 0]
    t = np.clip(np.sum((points[:, None] - a) * ab, axis=-1) / np.sum(ab * ab, axis=-1), 0.0, 1.0)
    return np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=-1).min(axis=1)


def check_contacts(mesh: trimesh.Trimesh, result: AutoGraspResult, normals_away_from_edges: bool = True) -> None:
    """Valid contacts lie on the mesh and their normals point into it (exact distance, finite differences).

    Normals are compared away from sharp edges only (and, with ``normals_away_from_edges``, all contacts
    must be away from them): within a grid cell or two of an edge the interpolated gradient blends the
    two faces' normals, by design of a grid SDF.
    """
    p = result.contact_points[result.valid].numpy()
    n = result.contact_normals[result.valid].numpy()
    assert len(p) > 0
    # On the mesh: to 0.1 mm away from sharp edges; within two grid cells of an edge the gradient used
    # for the projection blends the faces' normals, so there it may land up to 0.5 mm off.
    near_edge = distance_to_sharp_edges(mesh, p) <= 2 * math.sqrt(3) * SPACING
    off = np.abs(signed_distance(mesh, p))
    assert off[~near_edge].max(initial=0.0) < 1e-4 and off[near_edge].max(initial=0.0) < 5e-4
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-9)
    smooth = distance_to_sharp_edges(mesh, p) > 2 * math.sqrt(3) * SPACING
    assert smooth.all() or not normals_away_from_edges
    p, n = p[smooth], n[smooth]
    eps = 1e-4
    grad = np.stack([(signed_distance(mesh, p + eps * e) - signed_distance(mesh, p - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    grad /= np.linalg.norm(grad, axis=1, keepdims=True)
    assert (np.sum(n * grad, axis=1) < -0.98).all()


def test_closing_dofs_are_the_flexions() -> None:
    """The rule picks one flexion DOF per Barrett finger (not the shared spread), the Shadow fingers' J3 and J0
    and the thumb's J2 and J1 (not abduction J4, thumb rotation THJ5 or opposition THJ4); upper = flexed."""
    named = lambda hand: {f: [(hand.dof_names[c.dof], c.direction) for c in dofs] for f, dofs in closing_dofs(hand).items()}
    assert named(hand_of("barrett")) == {"f1": [("f1", 1)], "f2": [("f2", 1)], "f3": [("f3", 1)]}
    assert named(hand_of("shadow")) == {
        "ff": [("FFJ3", 1), ("FFJ0", 1)],
        "mf": [("MFJ3", 1), ("MFJ0", 1)],
        "rf": [("RFJ3", 1), ("RFJ0", 1)],
        "th": [("THJ2", 1), ("THJ1", 1)],
    }


def test_barrett_closes_onto_a_cylinder(barrett_cylinder) -> None:
    hand, cyl, sdf, q, T = barrett_cylinder
    result = close_fingers(hand, q, T, sdf, touch=TOUCH)
    check_closed(hand, cyl, sdf, q, T, result)
    assert bool(result.touched.all())  # the cylinder is within every finger's sweep
    check_contacts(cyl, result)
    assert result.contact_points.shape == (len(q), len(hand.contact_body), 3)
    # Closing a closed grasp changes nothing: fingers that touch at the start stay put.
    again = close_fingers(hand, result.q, T, sdf, touch=TOUCH)
    assert torch.equal(again.q, result.q) and bool(again.touched.all())


def test_barrett_closes_onto_box_edges(barrett_box) -> None:
    hand, box, sdf, q, T = barrett_box
    result = close_fingers(hand, q, T, sdf, touch=TOUCH)
    check_closed(hand, box, sdf, q, T, result)
    assert bool(result.touched.all())
    check_contacts(box, result, normals_away_from_edges=False)


def test_shadow_closes_around_a_cylinder_keeping_the_functional_finger(shadow_cylinder) -> None:
    hand, cyl, sdf, q, T = shadow_cylinder
    q = q.clone()
    q[:, hand.joint_names.index("FFJ3")] = 0.1  # the kept finger's pose must survive as given
    result = close_fingers(hand, q, T, sdf, keep_fingers=("ff",), touch=TOUCH)
    check_closed(hand, cyl, sdf, q, T, result, keep=("ff",))
    assert bool(result.touched[:, [hand.finger_index("mf"), hand.finger_index("rf")]].all())
    check_contacts(cyl, result)
    # Without keep_fingers the index closes too, and the others close as before.
    free = close_fingers(hand, q, T, sdf, touch=TOUCH)
    check_closed(hand, cyl, sdf, q, T, free)
    others = [j for j in range(hand.n_joints) if j not in hand.finger_joints["ff"]]
    assert torch.equal(free.q[:, others], result.q[:, others])


@pytest.mark.parametrize("name", ["barrett", "shadow"])
def test_nothing_in_reach_closes_every_finger_to_its_limit(name: str, barrett_box) -> None:
    hand = hand_of(name)
    sdf = barrett_box[2]
    T = pose(np.eye(3), [0.0, 0.0, 1.0]).repeat(2, 1, 1)
    q = hand.joints_from_dofs(torch.stack([torch.clamp(torch.zeros(hand.n_dof, dtype=torch.float64), hand.a_lower, hand.a_upper),
                                           0.5 * (hand.a_lower + hand.a_upper)]))
    closing = [c.dof for dofs in closing_dofs(hand).values() for c in dofs]
    widest = float((hand.a_upper - hand.a_lower)[closing].max())
    result = close_fingers(hand, q, T, sdf, max_steps=math.ceil(widest / 0.01) + 1)
    a = hand.dofs_from_joints(result.q)
    for dofs in closing_limits(hand).values():
        for d, lim in dofs:
            torch.testing.assert_close(a[:, d], torch.full((2,), lim, dtype=torch.float64), rtol=0, atol=1e-9)
    assert not bool(result.touched.any()) and not bool(result.valid.any())
    # The default 300 steps of 0.01 rad are too few for a closing DOF wider than 3 rad (the Shadow J0 spans 3.142):
    short = close_fingers(hand, q, T, sdf)
    assert torch.equal(short.q, result.q) == (widest <= 3.0)


def test_result_does_not_depend_on_batch_composition(barrett_box, barrett_cylinder) -> None:
    hand, _, sdf, q, T = barrett_cylinder
    q, T = torch.cat([q, barrett_box[3]]), torch.cat([T, barrett_box[4]])
    batch = close_fingers(hand, q, T, sdf)
    for b in range(len(q)):
        alone = close_fingers(hand, q[b : b + 1], T[b : b + 1], sdf)
        torch.testing.assert_close(alone.q[0], batch.q[b], rtol=0, atol=1e-12)
        assert torch.equal(alone.touched[0], batch.touched[b]) and torch.equal(alone.valid[0], batch.valid[b])


def test_float32_joints_come_back_float32_and_untouched_joints_exact(barrett_box) -> None:
    hand, _, sdf, q, T = barrett_box
    q32 = q.float()
    result = close_fingers(hand, q32, T, sdf)
    assert result.q.dtype == torch.float32
    spread = [hand.joint_names.index("f1_spread"), hand.joint_names.index("f2_spread")]
    assert torch.equal(result.q[:, spread], q32[:, spread])


def test_bad_arguments_say_what_was_expected(barrett_box) -> None:
    hand, _, sdf, q, T = barrett_box
    with pytest.raises(ValueError, match="step"):
        close_fingers(hand, q, T, sdf, step=0.0)
    with pytest.raises(ValueError, match="T_object_palm"):
        close_fingers(hand, q, T[:2], sdf)
    with pytest.raises(ValueError, match="q: expected shape"):
        close_fingers(hand, q[:, :3], T, sdf)
    with pytest.raises(HandSpecError, match="no finger 'thumb'"):
        close_fingers(hand, q, T, sdf, keep_fingers=("thumb",))


@pytest.mark.parametrize(("name", "kept"), [("shadow", "ff"), ("barrett", "f1")])
def test_with_self_collision_closing_fingers_stop_on_the_other_fingers(name: str, kept: str, barrett_box) -> None:
    """64 random hands far from any object (spreads, thumb rotation and the kept finger anywhere in their ranges, the
    other fingers open): closed without self-collision, most end with two fingers crossed (MuJoCo's contacts on the
    hand's MJCF: up to 13 mm deep on the Shadow Hand Lite, 22 mm on the Barrett); with it, none of those that start
    apart ends more than 1 mm into another finger (the collision spheres approximate the capsules), the kept finger
    is unchanged, and a finger that stopped short of its limits did so on another finger."""
    hand, sdf = hand_of(name), barrett_box[2]
    rng = np.random.default_rng(0)
    lo, hi = hand.a_lower.numpy(), hand.a_upper.numpy()
    a = rng.uniform(lo, hi, size=(64, hand.n_dof))
    closing = [c.dof for f, dofs in closing_dofs(hand).items() if f != kept for c in dofs]
    a[:, closing] = lo[closing]
    q = hand.joints_from_dofs(torch.as_tensor(a))
    T = pose(np.eye(3), [0.0, 0.0, 1.0]).repeat(len(q), 1, 1)
    apart = np.array([mujoco_finger_overlap(hand, qb.numpy()) == 0.0 for qb in q])
    assert apart.sum() >= 30
    crossing = close_fingers(hand, q, T, sdf, keep_fingers=(kept,), max_steps=400)
    result = close_fingers(hand, q, T, sdf, keep_fingers=(kept,), max_steps=400, self_collision=True)
    before = np.array([mujoco_finger_overlap(hand, qb.numpy()) for qb in crossing.q[apart]])
    after = np.array([mujoco_finger_overlap(hand, qb.numpy()) for qb in result.q[apart]])
    print(f"\n{name}: crossed without self-collision {int((before > 0.002).sum())}/{int(apart.sum())} "
          f"(deepest {1000 * before.max():.1f} mm); with it deepest {1000 * after.max():.2f} mm")
    assert (before > 0.002).mean() > 0.5 and before.max() > 0.01
    assert after.max() <= 0.001
    own = hand.finger_joints[kept]
    assert torch.equal(result.q[:, own], q[:, own])
    # Nothing but fingers is in reach: a finger short of its closing limits stopped on another finger.
    short = result.touched[torch.as_tensor(apart)]
    assert bool(short.any()) and not bool(crossing.touched.any())


def test_per_dof_closing_wraps_past_a_touching_link() -> None:
    """The planner's closing (GraspIt's rule: a DOF stops when a link it moves touches) keeps every
    invariant of this module's checks, never closes less than the finger-wise rule, and curls J0
    on where a proximal phalanx touched first."""
    cyl = trimesh.creation.cylinder(radius=0.025, height=0.10, sections=48)
    hand = hand_of("shadow")
    R_palm_obj = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    T = torch.linalg.inv(pose(R_palm_obj, [0.01, -0.0085 - 0.004 - 0.025, 0.10])).repeat(3, 1, 1)
    T[1, :3, 3] += torch.tensor([0.0, 0.004, 0.0])
    T[2, :3, 3] += torch.tensor([0.01, 0.0, 0.0])
    q = torch.zeros(3, hand.n_joints, dtype=torch.float64)
    q[:, hand.joint_names.index("THJ4")] = 0.6
    sdf = grid_of(cyl)
    whole = close_fingers(hand, q, T, sdf, keep_fingers=("ff",), touch=TOUCH)
    per_dof = close_fingers(hand, q, T, sdf, keep_fingers=("ff",), touch=TOUCH, per_dof=True)
    check_closed(hand, cyl, sdf, q, T, per_dof, keep=("ff",))
    check_contacts(cyl, per_dof)
    a_whole, a_dof = hand.dofs_from_joints(whole.q), hand.dofs_from_joints(per_dof.q)
    j0 = [hand.dof_names.index(n) for n in ("MFJ0", "RFJ0")]
    assert bool((a_dof[:, j0] >= a_whole[:, j0] - 1e-9).all())
    assert bool((a_dof[:, j0] > a_whole[:, j0] + 0.05).any()), "no finger curled on past a touching link"
