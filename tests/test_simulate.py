"""The simulate stage (stages/simulate.py, sim_protocol.py, sim_scene.py) against known physical outcomes.

The reference grasp is a Barrett power grasp of a horizontal cylinder, found here from the hand's
geometry alone (not from the code under test): the palm faces down over the cylinder at the lowest
height where its non-finger collision spheres clear the cylinder, and each finger closes to its
first contact (analytic sphere-to-cylinder distance). Forces are checked against F = ma on a free
body in closed form.
"""

from __future__ import annotations

import dataclasses
import shutil
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
import trimesh
from conftest import assert_artifacts_equal

from stages.artifacts import SimResults
from stages.errors import ConfigError, HandSpecError, StageInputError
from stages.hand_model import HandModel
from stages.object_model import ObjectModel, load_object
from stages.sim_protocol import (
    DIRECTIONS,
    GraspOutcome,
    Rollout,
    constant_force,
    ramp_force,
)
from stages.sim_scene import DecompositionSettings, SceneSpec, convex_decomposition, decomposition_key
from stages.simulate import (
    GraspInput,
    SimulateParams,
    check_actuation,
    closing_signs,
    run,
    table_ii_csv,
    table_ii_markdown,
    touching_dofs,
)

HANDS = Path(__file__).resolve().parents[1] / "data" / "hands"
R_CYL, L_CYL = 0.03, 0.14  # m: a 6 cm thick, 14 cm long bar along x, centred on the origin
MASS = 0.3  # kg
FLEXIONS = ("f1", "f2", "f3")


# ----------------------------------------------------------------------------------------------
# The reference grasp and objects


@pytest.fixture(scope="module")
def barrett() -> HandModel:
    return HandModel.load(HANDS / "barrett" / "grasp.yaml")


def _spheres(hand: HandModel, a: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Collision sphere centres (..., S, 3) at DOF values ``a`` (..., n_dof) and palm pose ``T``."""
    q = hand.joints_from_dofs(torch.as_tensor(a, dtype=torch.float64))
    return hand.spheres(q, torch.as_tensor(T)).numpy()


def _cylinder_gap(hand: HandModel, centres: np.ndarray) -> np.ndarray:
    """Sphere surface to cylinder surface distance (..., S), metres (inf beyond the cylinder's ends)."""
    radial = np.hypot(centres[..., 1], centres[..., 2])
    gap = radial - R_CYL - hand.sphere_radius.numpy()
    return np.where(np.abs(centres[..., 0]) <= L_CYL / 2, gap, np.inf)


@dataclasses.dataclass(frozen=True)
class ReferenceGrasp:
    T_object_palm: np.ndarray  # (4, 4)
    q: np.ndarray  # (n_joints,)
    f1_contact: np.ndarray  # (3,) surface point where f1 first touches


@pytest.fixture(scope="module")
def power_grasp(barrett: HandModel) -> ReferenceGrasp:
    return build_power_grasp(barrett)


def build_power_grasp(hand: HandModel) -> ReferenceGrasp:
    """The Barrett's power grasp of the bar, from its collision spheres and the bar's closed-form distance."""
    flex = [hand.dof_names.index(n) for n in FLEXIONS]
    a0 = np.zeros(hand.n_dof)
    a_bent = a0.copy()
    a_bent[flex] = 0.5
    fixed = np.abs(_spheres(hand, a_bent, np.eye(4)) - _spheres(hand, a0, np.eye(4))).sum(-1) < 1e-12
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # palm normal (+z of the palm) pointing down
    lo, hi = 0.0, 0.2
    for _ in range(40):  # lowest palm height with 1 mm clearance of the palm and knuckles
        T[2, 3] = 0.5 * (lo + hi)
        if _cylinder_gap(hand, _spheres(hand, a0, T))[fixed].min() < 0.001:
            lo = T[2, 3]
        else:
            hi = T[2, 3]
    T[2, 3] = hi
    a = a0.copy()
    grid = np.linspace(0.0, float(hand.a_upper[flex[0]]), 1000)
    f1_contact = np.zeros(3)
    for d in flex:  # each finger to its first contact
        A = np.tile(a0, (len(grid), 1))
        A[:, d] = grid
        S = _spheres(hand, A, T)
        moved = np.abs(S[-1] - S[0]).sum(-1) > 1e-9
        gap = _cylinder_gap(hand, S)[:, moved]
        k = int(np.argmax(gap.min(1) <= 0.0))
        assert gap[k].min() <= 0.0, "the finger never reaches the cylinder"
        a[d] = grid[k]
        if hand.dof_names[d] == "f1":
            c = S[k, np.nonzero(moved)[0][np.argmin(gap[k])]]
            f1_contact = np.array([c[0], *(R_CYL * c[1:] / np.linalg.norm(c[1:]))])
    q = hand.joints_from_dofs(torch.as_tensor(a)).numpy()
    return ReferenceGrasp(T, q, f1_contact)


def _cylinder_mesh() -> trimesh.Trimesh:
    mesh = trimesh.creation.cylinder(R_CYL, L_CYL, sections=48)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return mesh.subdivide_to_size(0.01)  # small faces, so a box selects a patch of the side


def cylinder(tmp: Path, point: np.ndarray, band: float, name: str = "bar") -> ObjectModel:
    """The bar with its functional part the band x in [band - 1.2 cm, band + 1.2 cm] all round (so it stays
    under a finger however the bar rolls about its axis), functional point ``point`` on it, t pressing inward.
    """
    path = tmp / f"{name}.stl"
    if not path.exists():
        _cylinder_mesh().export(path)
    inward = -np.array([0.0, point[1], point[2]]) / R_CYL
    return load_object(
        {
            "name": name,
            "mesh": {"source": "file", "path": str(path)},
            "functional_part": {"box": {"center": [band, 0.0, 0.0], "half_extents": [0.012, 0.04, 0.04]}},
            "function_direction": inward.tolist(),
            "functional_point": point.tolist(),
            "functional_finger": "index",
            "mass": MASS,
            "friction": 0.8,
        }
    )


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("simcache")


@pytest.fixture(scope="module")
def bar(cache: Path, power_grasp: ReferenceGrasp) -> ObjectModel:
    return cylinder(cache, power_grasp.f1_contact, band=power_grasp.f1_contact[0])


@pytest.fixture(scope="module")
def good(bar: ObjectModel, barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path) -> SimResults:
    return run(SimulateParams(), [GraspInput(power_grasp.T_object_palm, power_grasp.q)], bar, barrett, None, cache)


def _rot_x(angle: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(angle), np.sin(angle)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


# ----------------------------------------------------------------------------------------------
# Known outcomes


def test_power_grasp_of_a_cylinder_passes_every_step(good: SimResults) -> None:
    assert not good.rejected[0] and good.initial_penetration[0] < 0.001
    assert good.lift_ok[0] and good.lift_deviation[0] < 0.005
    assert good.press_ok[0] and good.press_force[0] >= 1.0 and good.press_deviation[0] < 0.01
    assert good.disturb_ok[0]
    assert np.all(good.disturb_deviation[0] < 0.005)  # a firm grasp moves millimetres under 4 N
    assert good.collapse_force[0] > 2 * good.disturb_force  # it holds far more than the disturbance
    assert good.passed[0]


def test_the_opened_hand_drops_the_object(
    bar: ObjectModel, barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    q_open = np.zeros(barrett.n_joints)
    # Precondition from the geometry: open, no flexing link is within the squeeze distance of the bar.
    a_open = np.zeros(barrett.n_dof)
    a_bent = a_open.copy()
    a_bent[[barrett.dof_names.index(n) for n in FLEXIONS]] = 0.5
    S = _spheres(barrett, a_open, power_grasp.T_object_palm)
    flexing = np.abs(_spheres(barrett, a_bent, power_grasp.T_object_palm) - S).sum(-1) > 1e-9
    assert _cylinder_gap(barrett, S)[flexing].min() > SimulateParams().squeeze_distance
    res = run(SimulateParams(), [GraspInput(power_grasp.T_object_palm, q_open)], bar, barrett, None, cache)
    assert not res.rejected[0]
    assert not res.lift_ok[0] and res.lift_deviation[0] > SimulateParams().max_deviation
    assert not res.passed[0]
    assert np.isnan(res.press_force[0]) and np.all(np.isnan(res.disturb_deviation[0]))  # nothing after the drop


def test_a_functional_finger_off_the_functional_part_fails_the_press(
    barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    # The same grasp; the functional part is a band near the far end, 1 cm beyond f1's side (x <= 3.75 cm).
    elsewhere = cylinder(cache, np.array([0.06, 0.0, -R_CYL]), band=0.06, name="bar_part_elsewhere")
    res = run(SimulateParams(), [GraspInput(power_grasp.T_object_palm, power_grasp.q)], elsewhere, barrett, None, cache)
    assert res.lift_ok[0] and res.disturb_ok[0]
    assert not res.press_ok[0] and res.press_force[0] == 0.0
    assert not res.passed[0]


def test_deep_initial_penetration_is_rejected_before_simulating(
    bar: ObjectModel, barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    T = power_grasp.T_object_palm.copy()
    T[2, 3] -= 0.015  # the palm face 1.4 cm into the bar
    seen: list[str] = []
    res = run(
        SimulateParams(), [GraspInput(T, power_grasp.q)], bar, barrett, None, cache,
        observer=lambda phase, _d: seen.append(phase),
    )
    assert res.rejected[0] and not res.passed[0]
    assert res.initial_penetration[0] > SimulateParams().max_penetration
    assert seen == []  # not one step simulated
    assert np.isnan(res.lift_deviation[0]) and np.isnan(res.collapse_force[0])
    # The threshold decides: with a generous one the same grasp is simulated.
    lax = dataclasses.replace(SimulateParams(), max_penetration=0.05)
    assert not run(lax, [GraspInput(T, power_grasp.q)], bar, barrett, None, cache).rejected[0]


@pytest.fixture(scope="module")
def shadow() -> HandModel:
    return HandModel.load(HANDS / "shadow_lite" / "grasp.yaml")


@pytest.fixture(scope="module")
def shadow_over_bar(shadow: HandModel) -> np.ndarray:
    """(4, 4) Shadow palm pose: palm face down over the bar, fingers across it (along +y), at the lowest
    height where every collision sphere of the open hand clears the bar by 1 mm (analytic distance)."""
    T = np.eye(4)
    T[:3, :3] = [[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]  # palm -y (its normal) down, +z along +y
    T[:2, 3] = [0.011, -0.06]  # the bar's axis under the palm's middle (palm x 1.1 cm, palm z 6 cm)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    a0 = np.zeros(shadow.n_dof)
    lo, hi = 0.0, 0.2
    for _ in range(40):
        T[2, 3] = 0.5 * (lo + hi)
        if _cylinder_gap(shadow, _spheres(shadow, a0, T)).min() < 0.001:
            lo = T[2, 3]
        else:
            hi = T[2, 3]
    T[2, 3] = hi
    return T


def test_the_opened_shadow_hand_drops_the_object(
    bar: ObjectModel, shadow: HandModel, shadow_over_bar: np.ndarray, cache: Path
) -> None:
    q_open = np.zeros(shadow.n_joints)
    S = _spheres(shadow, np.zeros(shadow.n_dof), shadow_over_bar)
    assert _cylinder_gap(shadow, S).min() > 0.0009  # no link touches the bar (nothing to squeeze)
    res = run(SimulateParams(), [GraspInput(shadow_over_bar, q_open)], bar, shadow, None, cache)
    assert res.finger == "ff" and not res.rejected[0]
    assert not res.lift_ok[0] and res.lift_deviation[0] > SimulateParams().max_deviation
    assert not res.passed[0] and np.all(np.isnan(res.disturb_deviation[0]))


def test_deep_initial_penetration_of_the_shadow_hand_is_rejected_before_simulating(
    bar: ObjectModel, shadow: HandModel, shadow_over_bar: np.ndarray, cache: Path
) -> None:
    T = shadow_over_bar.copy()
    T[2, 3] -= 0.015  # 1.5 cm lower: the palm 1.4 cm into the bar
    depth = -_cylinder_gap(shadow, _spheres(shadow, np.zeros(shadow.n_dof), T)).min()
    assert depth > 0.013  # the spheres' analytic depth
    seen: list[str] = []
    res = run(SimulateParams(), [GraspInput(T, np.zeros(shadow.n_joints))], bar, shadow, None, cache,
              observer=lambda phase, _d: seen.append(phase))
    assert res.rejected[0] and not res.passed[0] and seen == []
    assert res.initial_penetration[0] > SimulateParams().max_penetration
    assert res.initial_penetration[0] == pytest.approx(depth, abs=0.004)  # MuJoCo's geoms vs the spheres


def test_results_are_deterministic_and_independent_of_workers(
    bar: ObjectModel, barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    grasps = [
        GraspInput(power_grasp.T_object_palm, power_grasp.q),
        GraspInput(_rot_x(np.pi / 2) @ power_grasp.T_object_palm, power_grasp.q),
        GraspInput(power_grasp.T_object_palm, np.zeros(barrett.n_joints)),
    ]
    first = run(SimulateParams(), grasps, bar, barrett, None, cache)
    again = run(SimulateParams(), grasps, bar, barrett, None, cache)
    pooled = run(dataclasses.replace(SimulateParams(), workers=2), grasps, bar, barrett, None, cache)
    assert_artifacts_equal(again, first)
    assert_artifacts_equal(pooled, first)
    assert first.passed.tolist()[0] and not first.passed.tolist()[2]


# ----------------------------------------------------------------------------------------------
# Forces as specified: the applied wrench and F = ma on a free body


@pytest.fixture(scope="module")
def free_bar(bar: ObjectModel, barrett: HandModel, cache: Path) -> Rollout:
    """The bar alone: the hand a metre away, gravity off (the rollout's reset state), the bar released."""
    parts = convex_decomposition(bar, DecompositionSettings(), cache)
    spec = SceneSpec(barrett.meta.model_path, tuple(barrett.joint_names), "palm", tuple(parts), MASS, 0.8)
    rollout = Rollout(spec.build())
    assert rollout.model.body_mass[rollout.scene.object_body] == pytest.approx(MASS)
    return rollout


def _record(rollout: Rollout) -> list[tuple[np.ndarray, np.ndarray]]:
    far = np.eye(4)
    far[2, 3] = 1.0
    rollout.reset(far, np.zeros(rollout.scene.hand_qpos.size), np.zeros(rollout.model.nu), hold=False)
    log: list[tuple[np.ndarray, np.ndarray]] = []
    adr = rollout.scene.object_qpos[:3]  # the bar's origin is its centre of mass
    rollout.observer = lambda _p, d: log.append((d.xfrc_applied.copy(), d.qpos[adr].copy()))
    return log


def _discrete_displacement(accel: Callable[[int], float], n: int, h: float) -> float:
    """Position after n steps of MuJoCo's semi-implicit Euler (v += h a_k, then x += h v) from rest."""
    v = x = 0.0
    for k in range(n):
        v += h * accel(k)
        x += h * v
    return x


def test_the_disturbance_is_4_n_at_the_centre_of_mass_and_moves_a_free_body_by_f_over_m(free_bar: Rollout) -> None:
    rollout, h = free_bar, free_bar.dt
    log = _record(rollout)
    start = rollout.data.qpos[rollout.scene.object_qpos[:3]].copy()
    force, duration = 4.0 * DIRECTIONS[0], 0.2
    r = rollout.push(constant_force(force), duration, np.inf, np.inf, "disturb+x")
    n = round(duration / h)
    assert len(log) == n and not r.slipped
    body = rollout.scene.object_body
    for xfrc, _ in log:
        assert np.array_equal(xfrc[body], [4.0, 0, 0, 0, 0, 0])
        assert not np.delete(xfrc, body, axis=0).any()
    assert not rollout.data.xfrc_applied.any()  # removed afterwards
    moved = log[-1][1] - start
    a = 4.0 / MASS
    assert moved[0] == pytest.approx(_discrete_displacement(lambda _k: a, n, h), rel=1e-6)
    assert moved[0] == pytest.approx(0.5 * a * duration**2, rel=0.01)  # continuous F = ma
    assert np.abs(moved[1:]).max() < 1e-9 and r.max_angle < 1e-6  # at the centre of mass: no torque
    assert r.max_deviation == pytest.approx(np.linalg.norm(moved), rel=1e-6)


def test_the_collapse_ramp_rises_linearly_and_a_free_body_slips_at_the_closed_form_force(free_bar: Rollout) -> None:
    rollout, h = free_bar, free_bar.dt
    max_force, duration, limit = 30.0, 0.5, 0.02
    rate = max_force / duration
    log = _record(rollout)
    start = rollout.data.qpos[rollout.scene.object_qpos[:3]].copy()
    r = rollout.push(ramp_force(DIRECTIONS[3], max_force, duration), duration, np.inf, np.inf, "collapse")
    body = rollout.scene.object_body
    n = round(duration / h)
    for k, (xfrc, _) in enumerate(log):
        assert xfrc[body, :3] == pytest.approx([0.0, -rate * k * h, 0.0], abs=1e-12)
    moved = log[-1][1] - start
    assert -moved[1] == pytest.approx(_discrete_displacement(lambda k: rate * k * h / MASS, n, h), rel=1e-6)
    assert -moved[1] == pytest.approx(rate * duration**3 / (6 * MASS), rel=0.02)  # x = F_max T^2 / 6m
    # With the 2 cm limit the body leaves at x(t) = rate t^3 / 6m = limit, i.e. force rate t.
    _record(rollout)
    r = rollout.push(ramp_force(DIRECTIONS[3], max_force, duration), duration, limit, np.inf, "collapse")
    expected = rate * (6 * MASS * limit / rate) ** (1 / 3)
    assert r.slipped and r.slip_force == pytest.approx(expected, abs=2 * rate * h)


def test_the_protocol_applies_4_n_in_six_directions_then_ramps_the_weakest(
    bar: ObjectModel, barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    params = SimulateParams()
    forces: dict[str, list[np.ndarray]] = {}
    body = []

    def observe(phase: str, d: mujoco.MjData) -> None:
        forces.setdefault(phase, []).append(d.xfrc_applied[-1].copy())  # the object is the last body
        body.append(d.xfrc_applied[:-1].any())

    res = run(params, [GraspInput(power_grasp.T_object_palm, power_grasp.q)], bar, barrett, None, cache,
              observer=observe)
    assert not any(body)  # only the object is pushed
    n = round(params.disturb_time / params.timestep)
    for name, direction in zip(res.directions, DIRECTIONS, strict=True):
        f = np.array(forces[f"disturb{name}"])
        assert len(f) == n and np.array_equal(f[:, :3], np.tile(params.disturb_force * direction, (n, 1)))
        assert not f[:, 3:].any()
    for phase in ("approach", "close", "settle", "lift", "press", "release"):
        assert not np.array(forces[phase]).any()
    ramp = np.array(forces["collapse"])[:, :3]
    u = DIRECTIONS[res.weakest_direction[0]]
    rate = params.collapse_max_force / params.collapse_time
    k = np.arange(len(ramp))
    assert np.allclose(ramp, (rate * k * params.timestep)[:, None] * u, atol=1e-12)
    assert res.weakest_direction[0] == int(np.argmax(res.disturb_deviation[0]))
    assert ramp[-1] @ u <= params.collapse_max_force


# ----------------------------------------------------------------------------------------------
# Scene, decomposition and preparation


def test_the_object_has_the_spec_mass_and_the_inertia_of_a_cylinder(free_bar: Rollout) -> None:
    m, b = free_bar.model, free_bar.scene.object_body
    assert m.body_mass[b] == pytest.approx(MASS)
    expected = sorted([MASS * R_CYL**2 / 2, MASS * (3 * R_CYL**2 + L_CYL**2) / 12, MASS * (3 * R_CYL**2 + L_CYL**2) / 12])
    assert np.sort(m.body_inertia[b]) == pytest.approx(expected, rel=0.02)
    assert np.linalg.norm(m.body_ipos[b]) < 1e-4  # the centre, within the hull's 0.1 mm asymmetry


def test_a_non_convex_object_is_decomposed_and_cached(tmp_path: Path) -> None:
    a = trimesh.creation.box([0.1, 0.03, 0.03])
    b = trimesh.creation.box([0.03, 0.03, 0.1])
    b.apply_translation([0.035, 0.0, 0.065])
    ell = trimesh.boolean.union([a, b])
    path = tmp_path / "ell.stl"
    ell.export(path)
    obj = load_object({
        "name": "ell", "mesh": {"source": "file", "path": str(path)},
        "functional_part": {"box": {"center": [0.035, 0, 0.115], "half_extents": [0.01, 0.01, 0.002]}},
        "function_direction": [0, 0, -1], "functional_point": [0.035, 0, 0.115], "functional_finger": "index",
    })
    settings = DecompositionSettings()
    parts = convex_decomposition(obj, settings, tmp_path / "cache")
    volume = sum(trimesh.Trimesh(p).convex_hull.volume for p in parts)
    true_volume = 2 * 0.1 * 0.03 * 0.03  # the two boxes only touch
    assert len(parts) >= 2
    assert volume == pytest.approx(true_volume, rel=0.05)  # one hull would be 58 % too big
    cached = tmp_path / "cache" / f"coacd_{decomposition_key(obj, settings)}.npz"
    stamp = cached.stat().st_mtime_ns
    again = convex_decomposition(obj, settings, tmp_path / "cache")
    assert cached.stat().st_mtime_ns == stamp and all(np.array_equal(x, y) for x, y in zip(parts, again, strict=True))
    assert decomposition_key(obj, dataclasses.replace(settings, threshold=0.05)) != decomposition_key(obj, settings)


def test_closing_directions_follow_the_hands_flexion_axes(barrett: HandModel, power_grasp: ReferenceGrasp) -> None:
    signs = dict(zip(barrett.dof_names, closing_signs(barrett, power_grasp.q), strict=True))
    assert signs == {"spread": 0.0, "f1": 1.0, "f2": 1.0, "f3": 1.0}
    assert [barrett.dof_names[d] for d in barrett.own_dofs("f1")] == ["f1"]  # the spread is shared with f2
    shadow = HandModel.load(HANDS / "shadow_lite" / "grasp.yaml")
    s = dict(zip(shadow.dof_names, closing_signs(shadow, np.full(shadow.n_joints, 0.2)), strict=True))
    for f in ("FF", "MF", "RF"):
        assert (s[f"{f}J4"], s[f"{f}J3"], s[f"{f}J0"]) == (0.0, 1.0, 1.0)
    assert [shadow.dof_names[d] for d in shadow.own_dofs("ff")] == ["FFJ4", "FFJ3", "FFJ0"]


def test_only_fingers_touching_the_object_are_squeezed(
    barrett: HandModel, power_grasp: ReferenceGrasp, free_bar: Rollout
) -> None:
    touch = dict(zip(barrett.dof_names, touching_dofs(free_bar, barrett, power_grasp.T_object_palm,
                                                        power_grasp.q, 0.005), strict=True))
    assert touch["f1"] and touch["f2"] and touch["f3"]
    far = power_grasp.T_object_palm.copy()
    far[0, 3] += 0.3  # past the bar's end
    assert not touching_dofs(free_bar, barrett, far, power_grasp.q, 0.005).any()


# ----------------------------------------------------------------------------------------------
# Bad input


@dataclasses.dataclass(frozen=True)
class PlannedGrasps:
    """The fields of the planner's Grasps artifact that the stage reads."""

    T_object_palm: np.ndarray
    joints: np.ndarray
    finger: str
    object_name: str
    object_hash: str
    hand_name: str


def test_grasps_of_another_object_or_hand_are_refused(
    bar: ObjectModel, barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    ok = PlannedGrasps(power_grasp.T_object_palm[None], power_grasp.q[None], "f1", bar.name, bar.content_hash(),
                       barrett.name)
    assert run(SimulateParams(), ok, bar, barrett, None, cache).passed[0]
    with pytest.raises(StageInputError, match="planned for object 'drill'"):
        run(SimulateParams(), dataclasses.replace(ok, object_name="drill", object_hash="0" * 64), bar, barrett)
    with pytest.raises(StageInputError, match="planned for hand 'shadow_lite'"):
        run(SimulateParams(), dataclasses.replace(ok, hand_name="shadow_lite"), bar, barrett)
    with pytest.raises(StageInputError, match="functional finger 'f2', not 'f1'"):
        run(SimulateParams(), dataclasses.replace(ok, finger="f2"), bar, barrett, "index")
    with pytest.raises(StageInputError, match=r"expected \(1, 8\)"):
        run(SimulateParams(), [GraspInput(power_grasp.T_object_palm, np.zeros(5))], bar, barrett)
    with pytest.raises(StageInputError, match="no grasps"):
        run(SimulateParams(), [], bar, barrett)


def test_the_planners_grasps_artifact_is_read(
    bar: ObjectModel, barrett: HandModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    from conftest import random_artifact

    from stages.artifacts import Grasps

    planned = dataclasses.replace(
        random_artifact(Grasps, rows=2),
        T_object_palm=np.stack([power_grasp.T_object_palm, power_grasp.T_object_palm]),
        joints=np.stack([power_grasp.q, np.zeros(barrett.n_joints)]),
        joint_names=list(barrett.joint_names), finger="f1", object_name=bar.name, object_hash=bar.content_hash(),
        hand_name=barrett.name,
    )
    assert run(SimulateParams(), planned, bar, barrett, None, cache).passed.tolist() == [True, False]
    with pytest.raises(StageInputError, match="the grasps' joints are"):
        run(SimulateParams(), dataclasses.replace(planned, joint_names=barrett.joint_names[::-1]), bar, barrett)


def test_every_shipped_hand_has_one_unit_actuator_per_dof(bar: ObjectModel, cache: Path) -> None:
    parts = convex_decomposition(bar, DecompositionSettings(), cache)
    for folder in ("barrett", "shadow_lite"):
        hand = HandModel.load(HANDS / folder / "grasp.yaml")
        scene = SceneSpec(hand.meta.model_path, tuple(hand.joint_names), hand.meta.palm.body, tuple(parts), MASS,
                          0.8).build()
        check_actuation(scene, hand)
        # Actuator length per DOF: the Shadow's J0 tendon is J1 + J2 = a, the Barrett's A_spread drives f1_spread.
        drive = scene.actuator_length @ hand.coupling.numpy()
        assert np.allclose(drive, np.eye(hand.n_dof)), folder
        assert np.all(scene.model.actuator_forcelimited)


def _barrett_copy(tmp_path: Path, edit: Callable[[str], str]) -> HandModel:
    folder = tmp_path / "barrett"
    shutil.copytree(HANDS / "barrett", folder)
    xml = folder / "barrett.xml"
    xml.write_text(edit(xml.read_text()))
    return HandModel.load(folder / "grasp.yaml")


def test_a_hand_without_actuators_for_its_dof_is_refused(
    tmp_path: Path, bar: ObjectModel, power_grasp: ReferenceGrasp, cache: Path
) -> None:
    grasp = [GraspInput(power_grasp.T_object_palm, power_grasp.q)]
    bare = _barrett_copy(tmp_path / "a", lambda x: x[: x.index("<actuator>")] + x[x.index("</actuator>") + 11 :])
    with pytest.raises(HandSpecError, match="has no actuators"):
        run(SimulateParams(), grasp, bar, bare, None, cache)
    no_f3 = _barrett_copy(tmp_path / "b", lambda x: x.replace('<position name="A_f3" joint="f3_inner" class="inner"/>', ""))
    with pytest.raises(HandSpecError, match=r"DOF \['f3'\] have no actuator"):
        run(SimulateParams(), grasp, bar, no_f3, None, cache)
    unlimited = _barrett_copy(tmp_path / "c", lambda x: x.replace('forcerange="-1.8 1.8"', 'forcelimited="false"'))
    with pytest.raises(HandSpecError, match="no force limit"):
        run(SimulateParams(), grasp, bar, unlimited, None, cache)
    untied = _barrett_copy(tmp_path / "d", lambda x: x.replace(
        '<joint joint1="f3_outer" joint2="f3_inner" polycoef="0 0.333333 0 0 0"/>', ""))
    with pytest.raises(HandSpecError, match=r"joints \['f3_outer'\] are coupled"):
        run(SimulateParams(), grasp, bar, untied, None, cache)


def test_a_mesh_that_cannot_be_decomposed_is_refused(bar: ObjectModel, barrett: HandModel,
                                                     power_grasp: ReferenceGrasp) -> None:
    sheet = trimesh.Trimesh([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0]], [[0, 1, 2], [0, 2, 3]])
    flat = dataclasses.replace(bar, mesh=sheet, functional_faces=np.array([0]))
    with pytest.raises(StageInputError, match="cannot be decomposed into convex parts"):
        run(SimulateParams(), [GraspInput(power_grasp.T_object_palm, power_grasp.q)], flat, barrett)


def test_params_from_config() -> None:
    defaults = dataclasses.asdict(SimulateParams())
    assert SimulateParams.from_config(defaults) == SimulateParams()
    assert SimulateParams.from_config({**defaults, "workers": 2, "press_force": 2}).press_force == 2.0
    with pytest.raises(ConfigError, match="unknown key 'lift_hieght'"):
        SimulateParams.from_config({**defaults, "lift_hieght": 0.1})
    with pytest.raises(ConfigError, match=r"simulate.timestep = -0.002"):
        SimulateParams.from_config({**defaults, "timestep": -0.002})
    with pytest.raises(ConfigError, match="simulate.workers"):
        SimulateParams.from_config({**defaults, "workers": 0})
    with pytest.raises(ConfigError, match="simulate.max_hulls = 0"):
        SimulateParams.from_config({**defaults, "max_hulls": 0})
    missing = dict(defaults)
    del missing["squeeze"]
    with pytest.raises(ConfigError, match="simulate.squeeze = None"):
        SimulateParams.from_config(missing)


# ----------------------------------------------------------------------------------------------
# Results


def test_table_ii_row_in_markdown_and_csv(good: SimResults) -> None:
    row = good.table_ii_row()
    dev = 100 * good.disturb_deviation[good.passed].ravel()
    assert (row["successes"], row["trials"]) == (1, 1)
    assert row["deviation_mean_cm"] == pytest.approx(dev.mean()) and row["deviation_std_cm"] == pytest.approx(dev.std())
    assert row["collapse_mean_n"] == pytest.approx(good.collapse_force[0])
    md = table_ii_markdown([good, good]).splitlines()
    assert md[0] == "| object | hand | success / trials | object deviation (cm) | grasp collapse force (N) |"
    assert md[2].startswith(f"| bar | barrett | 1/1 | {row['deviation_mean_cm']:.2f} ± ") and len(md) == 4
    csv = table_ii_csv([good]).splitlines()
    assert csv[0].split(",")[:4] == ["object", "hand", "successes", "trials"]
    assert csv[1].startswith("bar,barrett,1,1,")
    assert good.summary().startswith("1/1 grasps pass (finger f1)")


def test_outcome_of_a_rejected_grasp_has_no_figures() -> None:
    out = GraspOutcome(rejected=True, initial_penetration=0.02)
    assert not out.passed and np.isnan(out.disturb_deviation).all()
