"""The reach stage: IK against forward kinematics, re-checks of reachable points, brute force, errors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from conftest import hand_of

from pipeline.config import compose
from stages import reach, sample
from stages.errors import StageInputError
from stages.hand_model import HandModel
from stages.object_geometry import signed_distance
from stages.object_model import load_object

PARAMS = reach.ReachParams(trials=16)
SAMPLE = sample.SampleParams(points=200, surface_samples=6000, sdf_spacing=0.003, sdf_margin=0.03)


@pytest.fixture(scope="module")
def remote_case():
    """The flat remote with the Shadow thumb: the object, hand, samples and a reach result."""
    cfg = compose(["+object=remote", "+hand=shadow"])
    obj = load_object(cfg["object"])
    hand = HandModel.load(cfg["hand"]["metadata"])
    samples = sample.run(SAMPLE, obj, seed=0)
    finger = reach.resolve_functional_finger(hand, obj)
    return obj, hand, samples, finger, reach.run(PARAMS, samples, obj, hand, finger, seed=0)


@pytest.mark.parametrize(("hand_name", "finger"), [("shadow", "ff"), ("shadow", "th"), ("barrett", "f1")])
def test_targets_from_forward_kinematics_are_found(hand_name: str, finger: str) -> None:
    hand = hand_of(hand_name)
    chain = reach.FingerChain(hand, finger)
    g = torch.Generator().manual_seed(0)
    n, restarts = 2000, 8
    span = chain.upper - chain.lower
    a_true = chain.lower + span * torch.rand(n, len(chain.dofs), generator=g, dtype=torch.float64)
    state = chain.pad(a_true)
    pad, normal = state.position, state.normal
    a0 = chain.lower + span * torch.rand(n * restarts, len(chain.dofs), generator=g, dtype=torch.float64)
    res = reach.solve_pad_ik(chain, pad.repeat(restarts, 1), normal.repeat(restarts, 1), a0, reach.ReachParams())
    ok = (res.position_error <= 3e-3) & (res.angle_error <= math.radians(25))
    found = ok.reshape(restarts, n).any(0).double().mean().item()
    print(f"{hand_name} {finger}: {100 * found:.2f} % of FK targets found with {restarts} restarts")
    assert found >= 0.99


def test_far_targets_are_unreachable() -> None:
    hand = hand_of("shadow")
    chain = reach.FingerChain(hand, "ff")
    g = torch.Generator().manual_seed(1)
    dirs = torch.nn.functional.normalize(torch.randn(500, 3, generator=g, dtype=torch.float64), dim=-1)
    target = 0.4 * dirs
    a0 = chain.lower + (chain.upper - chain.lower) * torch.rand(500, 3, generator=g, dtype=torch.float64)
    res = reach.solve_pad_ik(chain, target, dirs, a0, reach.ReachParams())
    assert torch.all(res.position_error > 0.2)


def test_reachable_points_recheck_with_plain_forward_kinematics(remote_case) -> None:
    obj, hand, samples, finger, out = remote_case
    assert out.reachable.any()
    chain = reach.FingerChain(hand, finger)
    f = hand.finger_index(finger)
    part = obj.mesh.submesh([obj.functional_faces], append=True)
    for i in np.nonzero(out.reachable)[0]:
        q = chain.q_rest.clone()
        q[chain.joints] = torch.tensor(out.finger_joints[i])
        T = torch.tensor(out.T_object_palm[i])
        pads = hand.pads(q, T_world_palm=T)
        # The contact at its offset along the pad meets the meeting point, which lies on the functional
        # part (exact distance to the part's faces) within the meeting disc around the functional point.
        R_pad = hand.pad_poses(q, T_world_palm=T)[f, :3, :3].numpy()
        contact = pads.position[f].numpy() + out.pad_offset[i] * R_pad @ hand.pad_axis[f].numpy()
        lo, hi = hand.pad_span[f].tolist()
        assert lo - 1e-9 <= out.pad_offset[i] <= hi + 1e-9
        assert np.linalg.norm(contact - out.meeting_point[i]) <= 3e-3
        assert np.linalg.norm(out.meeting_point[i] - obj.functional_point) <= PARAMS.meeting_radius + 1e-9
        _, to_part, _ = part.nearest.on_surface(out.meeting_point[i][None])
        assert to_part[0] <= 3e-3
        cos = float(pads.normal[f].numpy() @ obj.function_direction)
        assert math.degrees(math.acos(min(1.0, cos))) <= 25.0
        # Exact mesh distance (libigl), not the SDF grid: palm and finger spheres do not penetrate
        # beyond the tolerance (plus the grid's interpolation error, well under 1 mm).
        centers = hand.spheres(q, T_world_palm=T)[chain.sphere_mask].numpy()
        depth = hand.sphere_radius[chain.sphere_mask].numpy() - signed_distance(obj.mesh, centers)
        assert depth.max() <= PARAMS.penetration_tolerance + 1e-3
        # The palm sits on the approach point, facing into the object.
        palm = hand.palm_frame(T)
        np.testing.assert_allclose(palm.position[0].numpy(), samples.points[i] + hand.meta.palm.standoff * samples.normals[i], atol=1e-9)
        assert float(palm.normal[0].numpy() @ samples.normals[i]) == pytest.approx(-1.0)
    # Unreachable points score zero; normalised scores are in [0, 1] with the p99 point at 1.
    assert np.all(out.score[~out.reachable] == 0)
    assert out.score_normalised.min() >= 0 and out.score_normalised.max() == pytest.approx(1.0)
    assert out.vertex_score.shape == (len(obj.mesh.vertices),)


@pytest.mark.parametrize(("hand_name", "finger"), [("shadow", "ff"), ("shadow", "th"), ("barrett", "f1")])
def test_reach_envelope_skips_only_targets_no_configuration_reaches(hand_name: str, finger: str) -> None:
    """Targets the envelope calls beyond reach are farther than the tolerances from every pad position.

    Reference: 500,000 fresh configurations and pad offsets (another seed than the envelope's), by
    plain forward kinematics; the roll-invariant distance of a target to them bounds what any roll
    can reach. Targets are drawn around the finger's workspace so that both kinds occur.
    """
    hand = hand_of(hand_name)
    chain = reach.FingerChain(hand, finger)
    env = reach.ReachEnvelope(chain)
    g = torch.Generator().manual_seed(7)
    F = len(chain.dofs)
    u = torch.rand(500_000, F + 1, generator=g, dtype=torch.float64)
    a = chain.lower + (chain.upper - chain.lower) * u[:, :F]
    s = chain.span_lo + (chain.span_hi - chain.span_lo) * u[:, F]
    h_ref, rho_ref = reach.ReachEnvelope.coordinates(hand, chain.pad(a, s).position)
    # Every reference pad position lies inside the envelope (sampling gaps below the slack).
    assert float(env.distance(h_ref, rho_ref).max()) <= reach.ENVELOPE_SLACK
    # Targets: reference pad positions pushed outward by 0-80 mm.
    n = 1000
    pick = torch.randint(0, len(h_ref), (n,), generator=g)
    push = 0.08 * torch.rand(n, 2, generator=g, dtype=torch.float64)
    sign = torch.where(torch.rand(n, generator=g) < 0.5, -1.0, 1.0).to(torch.float64)
    h_t, rho_t = h_ref[pick] + sign * push[:, 0], rho_ref[pick] + push[:, 1]
    params = reach.ReachParams()
    margin = params.position_tolerance + params.meeting_radius + reach.ENVELOPE_SLACK
    beyond = env.distance(h_t, rho_t) > margin
    assert 0.2 < float(beyond.float().mean()) < 0.9
    nearest = torch.cdist(torch.stack([h_t, rho_t], -1)[beyond], torch.stack([h_ref, rho_ref], -1)).amin(-1)
    assert float(nearest.min()) > params.position_tolerance + params.meeting_radius


def test_brute_force_rarely_finds_what_the_stage_missed(remote_case) -> None:
    obj, hand, samples, finger, out = remote_case
    rng = np.random.default_rng(0)
    missed = np.nonzero(~out.reachable)[0]
    sub = rng.choice(missed, size=min(40, len(missed)), replace=False)
    subset = dataclasses.replace(samples, points=samples.points[sub], normals=samples.normals[sub], faces=samples.faces[sub])
    brute = reach.ReachParams(trials=PARAMS.trials * 50)
    try:
        found = reach.run(brute, subset, obj, hand, finger, seed=1).reachable.mean()
    except StageInputError:
        found = 0.0
    print(f"brute force with 50x restarts found {100 * found:.1f} % of {len(sub)} points the stage called unreachable")
    assert found <= 0.05


def test_unknown_or_unusable_functional_finger(remote_case) -> None:
    obj, hand, _, _, _ = remote_case
    with pytest.raises(StageInputError, match="'pinky' is not a role or finger"):
        reach.resolve_functional_finger(hand, obj, "pinky")
    with pytest.raises(StageInputError, match="'rf' of hand 'shadow_lite' cannot be functional"):
        reach.resolve_functional_finger(hand, obj, "rf")
    assert reach.resolve_functional_finger(hand, obj, "index") == "ff"


def test_out_of_reach_functional_point_says_so(remote_case) -> None:
    obj, hand, samples, finger, _ = remote_case
    far = dataclasses.replace(obj, functional_point=obj.functional_point + np.array([0.0, 0.0, 0.5]))
    far_samples = dataclasses.replace(samples, object_hash=far.content_hash())
    # One line that names the tool telling the hand's geometry from too few trials.
    with pytest.raises(StageInputError, match=r"^[^\n]*reachable fraction 0 of 200 points.*pipeline\.reach_certificate"):
        reach.run(PARAMS, far_samples, far, hand, finger, seed=0)


def test_bad_reach_params() -> None:
    from stages.errors import ConfigError

    base = dataclasses.asdict(reach.ReachParams())
    for key, value in [("trials", 0), ("position_tolerance", 0.0), ("angle_tolerance_deg", -5.0), ("iterations", "x"),
                       ("damping", 0.0)]:
        with pytest.raises(ConfigError, match=f"reach.{key}"):
            reach.ReachParams.from_config({**base, key: value})


def test_remote_region_lies_on_the_back_and_sides_below_the_button(tmp_path) -> None:
    """Sanity on a real shape: the thumb presses the button, so the palm holds the body from below/aside."""
    from pipeline.runner import run_pipeline

    cfg = compose(["+object=remote_slim", "+hand=shadow", "stages=[sample,reach,cluster]", f"store.path={tmp_path / 'store'}"])
    result = run_pipeline(cfg, show_progress=False, log=lambda line: None)
    samples, heatmap = result.artifacts["sample"], result.artifacts["cluster"]
    obj = load_object(cfg["object"])
    region = heatmap.region
    assert region.sum() >= 5
    pts, normals = samples.points[region], samples.normals[region]
    # Below the button's top, mostly facing down or sideways (not the top face), and behind the button.
    assert np.all(pts[:, 2] < obj.functional_point[2])
    assert normals[:, 2].mean() < 0.3 and np.mean(normals[:, 2] > 0.9) < 0.2
    assert pts[:, 0].mean() < obj.functional_point[0]


def _refined_region(object_name: str) -> tuple:
    """The default pipeline's sample -> reach -> cluster for an object with the Shadow hand.

    Returns the object, the region's points and normals, the approach points and the reach result.
    """
    from stages import cluster

    cfg = compose([f"+object={object_name}", "+hand=shadow"])
    obj = load_object(cfg["object"])
    hand = HandModel.load(cfg["hand"]["metadata"])
    samples = sample.run(sample.SampleParams.from_config(cfg["sample"]), obj, seed=0)
    finger = reach.resolve_functional_finger(hand, obj)
    out = reach.run(reach.ReachParams.from_config(cfg["reach"]), samples, obj, hand, finger, seed=0)
    heat = cluster.run(cluster.ClusterParams.from_config(cfg["cluster"]), out, samples, obj)
    return obj, samples.points[heat.region], samples.normals[heat.region], samples.points, out


def _drill_grip(obj, points: np.ndarray) -> np.ndarray:
    """(N,) bool: the generated drill's points on the grip behind the trigger (5 mm or more behind its face
    along t, z between the battery's top at 6.5 cm and the housing at 17.5 cm)."""
    behind = (points - obj.functional_point) @ obj.function_direction > 0.005
    return behind & (points[:, 2] > 0.065) & (points[:, 2] < 0.175)


def test_drill_region_lies_behind_the_trigger_above_the_battery() -> None:
    """Drill (t = -x: the trigger is pulled toward the grip): the palm belongs behind the trigger.

    The generator's layout: battery z in [0, 0.065], grip z in [0.065, 0.175], housing above, the
    trigger's front face at the functional point. Checks: every region point lies behind the trigger
    face (along t) and above the battery. The issue's stronger expectation, the grip itself, does not
    hold for the Shadow Hand Lite: with its flat palm's centre on a grip point, the index knuckle
    sits 45 mm along and 8.5 mm off the palm face, and the trigger's front face is 71 mm in front of
    the grip's back. Of the 73 grip approach points behind the trigger, the best trial of about half
    ends with the pad out of reach (position error above tolerance, J4 or J3 at a limit), a third
    with the pad normal off t, an eighth in collision (mostly the palm box in the housing's or the
    battery's overhang), and 2 are reachable (64 trials). Treating J1 and J2 as independent (the
    tendon's underactuation) raises that to 4, and a 45 degree pad tolerance to 4-6: neither is the
    cause. The selected cluster is on the rear housing's side; the test prints the grip's outcomes
    and the region's fraction at grip height.
    """
    from stages.artifacts import REACH_OUTCOMES

    obj, points, _, approach, out = _refined_region("drill")
    behind = (points - obj.functional_point) @ obj.function_direction > 0.005
    above_battery = points[:, 2] > 0.065
    on_grip = points[:, 2] < 0.175
    grip = _drill_grip(obj, approach)
    why = np.bincount(out.outcome[grip], minlength=len(REACH_OUTCOMES))
    print(f"drill: {len(points)} region points, {behind.mean():.0%} behind the trigger, {on_grip.mean():.0%} at grip height")
    print(f"drill grip points behind the trigger: {int(grip.sum())}, best outcome "
          + ", ".join(f"{n} {c}" for n, c in zip(REACH_OUTCOMES, why.tolist(), strict=True)))
    assert len(points) >= 5
    assert behind.all() and above_battery.all()


@pytest.mark.parametrize(("obj_name", "hand_name"), [("drill", "shadow"), ("remote", "shadow"), ("spray", "barrett")])
def test_benchmark_sequential_reference_solves_the_stage_problem(obj_name: str, hand_name: str) -> None:
    """benchmarks/bench_reach.py's sequential reference (pinocchio, one trial at a time) must do the stage's work:
    from the same placements and starts it ends where the batched phases end (fixed roll with pruning, then the
    roll phase), so the benchmark's ratio compares equal problems."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_reach.py"
    spec = importlib.util.spec_from_file_location("bench_reach", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)

    cfg = compose([f"+object={obj_name}", f"+hand={hand_name}"])
    obj, hand = load_object(cfg["object"]), HandModel.load(cfg["hand"]["metadata"])
    samples = sample.run(SAMPLE, obj, seed=0)
    finger = reach.resolve_functional_finger(hand, obj)
    chain, params = reach.FingerChain(hand, finger), reach.ReachParams()
    gen = torch.Generator().manual_seed(1)
    T = reach.palm_placements(hand, samples.points, samples.normals, 8, gen).reshape(-1, 4, 4)
    R, p = T[:, :3, :3], T[:, :3, 3]
    target = (R.transpose(-1, -2) @ (torch.as_tensor(obj.functional_point) - p).unsqueeze(-1)).squeeze(-1)
    direction = torch.as_tensor(obj.function_direction) @ R
    a0 = chain.lower + (chain.upper - chain.lower) * torch.rand(len(T), len(chain.dofs), generator=gen,
                                                                dtype=torch.float64)
    # Trials near the point exercise every phase: keep those the first phase brings within the roll radius.
    first = reach._first_phase(chain, target, direction, a0, params)
    near = first.position_error <= reach.ROLL_PHASE_RADIUS * params.position_tolerance
    pick = torch.cat([torch.nonzero(near).flatten()[:12], torch.nonzero(~near).flatten()[:12]])
    fine = reach.solve_pad_ik(chain, target[pick], direction[pick], first.dofs[pick],
                              dataclasses.replace(params, iterations=0), refine_roll=True,
                              s0=first.pad_offset[pick], m0=first.meeting_offset[pick])
    solver = bench.SequentialIK(hand, chain, params)
    assert int(near[pick].sum()) >= 4
    for k, i in enumerate(pick.tolist()):
        ref = solver.solve(target[i].numpy(), direction[i].numpy(), a0[i].numpy())
        ours = fine if bool(near[i]) else first
        j = k if bool(near[i]) else i
        np.testing.assert_allclose(ref["a"], ours.dofs[j].numpy(), atol=1e-7)
        assert ref["s"] == pytest.approx(float(ours.pad_offset[j]), abs=1e-8)
        np.testing.assert_allclose(ref["m"], ours.meeting_offset[j].numpy(), atol=1e-8)
        assert ref["phi"] == pytest.approx(float(ours.roll[j]), abs=1e-7)
        assert ref["err"] == pytest.approx(float(ours.position_error[j]), abs=1e-8)


def _placed_pads(chain: reach.FingerChain, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Random palm placements and finger configurations, by forward kinematics: the approach points and
    normals (object frame = the palm frame turned by a random rotation) and the pad's positions and normals."""
    hand = chain.hand
    g = torch.Generator().manual_seed(seed)
    F = len(chain.dofs)
    u = torch.rand(n, F + 1, generator=g, dtype=torch.float64)
    a = chain.lower + (chain.upper - chain.lower) * u[:, :F]
    s = chain.span_lo + (chain.span_hi - chain.span_lo) * u[:, F]
    pad = chain.pad(a, s)
    q, _ = torch.linalg.qr(torch.randn(n, 3, 3, generator=g, dtype=torch.float64))
    R = q * torch.sign(torch.linalg.det(q))[:, None, None]  # object-from-palm rotations
    offset = 0.1 * torch.randn(n, 3, generator=g, dtype=torch.float64)
    normal = -(R @ hand.palm_approach)  # the approach axis is -n
    point = (R @ hand.palm_point) + offset - hand.meta.palm.standoff * normal
    pad_pos = (R @ pad.position.unsqueeze(-1)).squeeze(-1) + offset
    pad_nrm = (R @ pad.normal.unsqueeze(-1)).squeeze(-1)
    return point.numpy(), normal.numpy(), pad_pos.numpy(), pad_nrm.numpy()


CHAINS = [("shadow", "ff"), ("barrett", "f1"), ("shadow", "th")]


@pytest.mark.parametrize(("hand_name", "finger"), CHAINS)
def test_certificate_rates_bound_the_pad_motion(hand_name: str, finger: str) -> None:
    """The certificate's rate bounds (pipeline/reach_certificate.py) hold for forward kinematics: from random box
    centres to random configurations inside boxes of random half-widths (up to 0.3 rad), the pad moves at
    most sum_d |da_d| rate_d + |ds| with the box's local rates, and at most the global ones, and its normal
    turns at most sum_d |da_d| turn_d."""
    from pipeline.reach_certificate import chain_rates

    chain = reach.FingerChain(hand_of(hand_name), finger)
    rates = chain_rates(chain)
    g = torch.Generator().manual_seed(1)
    F, n = len(chain.dofs), 4000
    width = chain.upper - chain.lower
    half = 0.3 * torch.rand(n, F, generator=g, dtype=torch.float64) ** 2
    centre = chain.lower + half + (width - 2 * half).clamp_min(0) * torch.rand(n, F, generator=g, dtype=torch.float64)
    half_s = 0.5 * (chain.span_hi - chain.span_lo) * torch.rand(n, generator=g, dtype=torch.float64)
    s0 = torch.full_like(half_s, 0.5 * (chain.span_lo + chain.span_hi))
    da = half * (2 * torch.rand(n, F, generator=g, dtype=torch.float64) - 1)
    ds = half_s * (2 * torch.rand(n, generator=g, dtype=torch.float64) - 1)
    _, _, axes = chain.hand.tree.forward_body(chain.joint_values(centre), chain.pad_body)
    p0 = chain.pad(centre, s0)
    anchors = torch.stack([axes[j][1] for j in chain.joints], dim=-2)
    local = rates.local(torch.linalg.norm(p0.position.unsqueeze(-2) - anchors, dim=-1), half, half_s)
    p1 = chain.pad(centre + da, s0 + ds)
    moved = torch.linalg.norm(p1.position - p0.position, dim=-1)
    turned = torch.arccos((p0.normal * p1.normal).sum(-1).clamp(-1, 1))
    assert bool((moved <= (da.abs() * local).sum(-1) + ds.abs() + 1e-12).all())
    assert bool((local <= rates.position + 1e-15).all())
    assert bool((turned <= da.abs() @ rates.turn + 1e-9).all())
    # Not vacuous: the local rates are tighter than the global ones, and some steps come near them.
    small = half.amax(-1) < 0.05
    assert float(local[small].mean()) < 0.9 * float(rates.position.mean())
    assert float((moved / ((da.abs() * local).sum(-1) + ds.abs())).max()) > 0.3


@pytest.mark.parametrize(("hand_name", "finger"), CHAINS)
def test_certificate_serves_forward_kinematics_poses_and_excludes_far_targets(hand_name: str, finger: str) -> None:
    """The certificate at tight tolerances (0.5 mm, 2 degrees, no meeting disc): a target placed by forward
    kinematics at a random palm pose and configuration, facing the pad's normal, is never proven impossible
    and mostly gets a witness; the same target 0.3 m farther along the approach axis (no finger is that long)
    is proven impossible; facing away from the pad's normal, most are not possible."""
    from pipeline.reach_certificate import certify_reach

    chain = reach.FingerChain(hand_of(hand_name), finger)
    params = dataclasses.replace(reach.ReachParams(), position_tolerance=0.0005, angle_tolerance_deg=2.0, meeting_radius=0.0)
    points, normals, pad_pos, pad_nrm = _placed_pads(chain, 20, seed=3)
    served, far, away = [], [], []
    for i in range(len(points)):
        one = (chain, params, points[i : i + 1], normals[i : i + 1])
        c = certify_reach(*one, pad_pos[i], pad_nrm[i])
        assert not c.impossible[0], f"pose {i}: a forward-kinematics pose proven impossible"
        served.append(c.possible[0])
        far.append(certify_reach(*one, pad_pos[i] - 0.3 * normals[i], pad_nrm[i]).impossible[0])
        away.append(certify_reach(*one, pad_pos[i], -pad_nrm[i]).possible[0])
    print(f"{hand_name}/{finger}: {sum(served)} of {len(served)} poses served, {sum(far)} far targets excluded, "
          f"{sum(away)} facing away served")
    assert np.mean(served) >= 0.9 and all(far) and np.mean(away) < 0.5


def _certified(obj_name: str, hand_name: str, every: int = 1) -> tuple:
    """The default sample and reach of a pair, and the certificate of every ``every``-th approach point.

    Returns the object, hand, chain, reach params, the samples, the certified points' indices, the stage's
    reachable flags and outcomes at them, and the certificate (its rows: those points)."""
    from pipeline.reach_certificate import certify_reach

    cfg = compose([f"+object={obj_name}", f"+hand={hand_name}"])
    obj = load_object(cfg["object"])
    hand = HandModel.load(cfg["hand"]["metadata"])
    params = reach.ReachParams.from_config(cfg["reach"])
    samples = sample.run(sample.SampleParams.from_config(cfg["sample"]), obj, seed=0)
    finger = reach.resolve_functional_finger(hand, obj)
    chain = reach.FingerChain(hand, finger)
    out = reach.run(params, samples, obj, hand, finger, seed=0)
    rows = np.arange(0, len(samples.points), every)
    cert = certify_reach(chain, params, samples.points[rows], samples.normals[rows], obj.functional_point,
                         obj.function_direction)
    return obj, hand, chain, params, samples, rows, out.reachable[rows], out.outcome[rows], cert


def _outcomes(outcome: np.ndarray, mask: np.ndarray) -> str:
    """The stage's best-trial outcomes (N,) at the points ``mask`` (N,), in words."""
    from stages.artifacts import REACH_OUTCOMES

    counts = np.bincount(outcome[mask], minlength=len(REACH_OUTCOMES))
    return ", ".join(f"{c} {n}" for n, c in zip(REACH_OUTCOMES, counts.tolist(), strict=True) if c)


@pytest.mark.parametrize(
    ("obj_name", "hand_name", "every"),
    [("drill", "shadow", 1), ("aerosol", "shadow", 1), ("remote", "barrett", 1), ("spray", "barrett", 1),
     ("remote_slim", "shadow", 5)],
)
def test_stage_reaches_only_certified_points_and_the_drill_grip_is_out_of_reach(
    obj_name: str, hand_name: str, every: int
) -> None:
    """Soundness against the independent certificate (branch and bound over the finger's DOF, pad and meeting
    offsets, the roll in closed form): no point the stage calls reachable is one proven impossible, and every
    witness re-checks with plain forward kinematics at its roll (pad within 3 mm of a meeting point inside the
    1 cm disc, within 25 degrees of t, DOF within limits). A witness whose palm and finger do not penetrate the
    object and whose meeting point lies on the functional part (the stage's own tests of both) is a solution:
    at points the stage calls unreachable, those are solutions it missed, at most 5 % of such points (issue #3's
    bound for a brute-force reference).

    Measured 2026-12-21 (default sample and reach; the test prints the counts): of the 73 approach points on
    the drill's grip behind the trigger (z 6.5-17.5 cm, 5 mm or more behind the trigger face along t), the
    Shadow index provably serves none of 58, whatever the solver, collisions ignored; a witness serves 14 (the
    stage reaches 2, and collides at 9). The Barrett's f1 serves at most 13 of the remote's 500 points (the
    stage reaches 3). The Shadow thumb on the slim remote (4 DOF) is certified on every 5th point. Solutions
    missed: 2 of the drill's 474 unreachable points, 13 of the aerosol's 430."""
    from pipeline.reach_certificate import palm_rotation, witness_poses, witness_solutions

    obj, hand, chain, params, samples, rows, reachable, outcome, cert = _certified(obj_name, hand_name, every)
    points, normals = samples.points[rows], samples.normals[rows]
    print(f"{obj_name}/{hand_name}: {int(cert.impossible.sum())} impossible, {int(cert.possible.sum())} "
          f"possible, {int(cert.undecided.sum())} undecided of {len(rows)} points "
          f"({cert.rounds} rounds); the stage reaches {int(reachable.sum())}; "
          f"its best trial at the possible points: {_outcomes(outcome, cert.possible)}")
    assert reachable.sum() > 0 and not np.any(reachable & cert.impossible)
    assert cert.impossible.mean() > 0.3  # the certificate decides
    # Every witness by plain forward kinematics: the palm on its approach point at the witness's roll.
    ok = np.nonzero(cert.possible)[0]
    n = torch.as_tensor(normals[ok])
    n = n / torch.linalg.norm(n, dim=-1, keepdim=True)
    R = palm_rotation(hand.palm_approach, n, torch.as_tensor(cert.roll[ok]))
    assert torch.allclose(R @ hand.palm_approach, -n, atol=1e-12)
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=R.dtype).expand_as(R), atol=1e-12)
    dofs = torch.as_tensor(cert.dofs[ok])
    assert bool(((dofs >= chain.lower) & (dofs <= chain.upper)).all())
    pad = chain.pad(dofs, torch.as_tensor(cert.pad_offset[ok]))
    contact = torch.as_tensor(points[ok]) + hand.meta.palm.standoff * n
    pos = contact + (R @ (pad.position - hand.palm_point).unsqueeze(-1)).squeeze(-1)
    normal = (R @ pad.normal.unsqueeze(-1)).squeeze(-1)
    offset = torch.as_tensor(cert.meeting_offset[ok])
    t = torch.as_tensor(obj.function_direction) / np.linalg.norm(obj.function_direction)
    assert float(torch.linalg.norm(offset, dim=-1).max()) <= params.meeting_radius + 1e-12
    assert float((offset @ t).abs().max()) < 1e-12
    error = torch.linalg.norm(pos - torch.as_tensor(obj.functional_point) - offset, dim=-1)
    assert float(error.max()) <= params.position_tolerance
    assert float(torch.arccos((normal @ t).clamp(-1, 1)).max()) <= math.radians(params.angle_tolerance_deg)
    # Witnesses that are solutions by the stage's own collision and part tests.
    T = witness_poses(hand, cert, points, normals)
    assert torch.allclose(T[:, :3, :3], R) and torch.allclose(T[:, :3, 3] + R @ hand.palm_point, contact)
    solved = witness_solutions(chain, cert, samples, rows, obj.functional_point, params)
    assert not np.any(solved & ~cert.possible)
    unreachable = ~reachable
    missed = int((solved & unreachable).sum())
    print(f"{obj_name}/{hand_name}: {int(solved.sum())} witnesses are solutions; the stage misses {missed} of its "
          f"{int(unreachable.sum())} unreachable points")
    assert missed <= 0.05 * unreachable.sum()
    if obj_name == "remote":
        assert (~cert.impossible).sum() <= 20  # the Barrett's f1 serves few palm placements on the flat remote
    if obj_name == "drill":
        grip = _drill_grip(obj, points)
        print(f"drill grip: {int((grip & cert.impossible).sum())} of {int(grip.sum())} points no configuration "
              f"serves, {int((grip & cert.possible).sum())} served by a witness, {int((grip & cert.undecided).sum())} "
              f"undecided; the stage's best trial at the served ones: {_outcomes(outcome, grip & cert.possible)}")
        assert (grip & cert.impossible).sum() >= 0.7 * grip.sum()
