"""Plausible stand-in reach and cluster results, so figure and recording tests need no IK run.

Not the method: scores are a smooth function of position and reachability is random.
"""

from __future__ import annotations

import numpy as np

from pipeline.figures import frame_from_z
from stages.artifacts import REACH_OUTCOMES, ApproachSamples, Heatmap, ReachMap
from stages.hand_model import HandModel
from stages.object_model import ObjectModel
from stages.reach import interpolate_to_vertices, resolve_functional_finger


def synthetic_results(
    obj: ObjectModel,
    hand: HandModel,
    samples: ApproachSamples,
    *,
    finger: str | None = None,
    reachable_fraction: float = 0.3,
    seed: int = 0,
) -> tuple[ReachMap, Heatmap]:
    """Plausible stand-in reach and cluster results, for previews and tests (not the method).

    Scores are a smooth function of position (highest near the functional point); a random
    ``reachable_fraction`` of the points is reachable; the palm sits on each approach point
    (contact point at p + standoff * n, outward normal along -n, fingers pointing toward the
    functional point) with the functional finger's chain joints at mid-range. The selected
    region is the reachable points within 0.15 object diagonals of the best one.

    Args:
        obj: the object.
        hand: the hand.
        samples: approach points on ``obj``.
        finger: functional finger (role or name); default the object's.
        reachable_fraction: share of reachable points, in (0, 1].
        seed: random seed.
    """
    rng = np.random.default_rng(seed)
    finger = resolve_functional_finger(hand, obj, finger)
    pts = np.asarray(samples.points, dtype=np.float64)
    nrm = np.asarray(samples.normals, dtype=np.float64)
    nrm = nrm / np.linalg.norm(nrm, axis=1, keepdims=True)
    n = len(pts)
    fp = np.asarray(obj.functional_point, dtype=np.float64)
    diag = float(np.linalg.norm(obj.mesh.extents))
    d = np.linalg.norm(pts - fp, axis=1)
    smooth = np.exp(-0.5 * (d / (0.3 * diag)) ** 2) * (0.8 + 0.2 * np.sin(25.0 * pts[:, 0] + 12.0 * pts[:, 2]))
    reachable = np.zeros(n, dtype=bool)
    reachable[rng.choice(n, size=max(1, round(reachable_fraction * n)), replace=False)] = True
    score = np.where(reachable, 0.02 * smooth, 0.0)
    p99 = float(np.quantile(score[reachable], 0.99))
    score_normalised = np.clip(score / p99, 0.0, 1.0)
    outcome = np.where(reachable, len(REACH_OUTCOMES) - 1, rng.integers(0, len(REACH_OUTCOMES) - 1, n)).astype(np.int8)
    trials = 8
    outcome_counts = np.zeros((n, len(REACH_OUTCOMES)), dtype=np.int32)
    outcome_counts[np.arange(n), outcome] = trials

    # Palm placements.
    a_palm = hand.palm_approach.detach().cpu().numpy()
    c_palm = hand.palm_point.detach().cpu().numpy()
    f = hand.finger_index(finger)
    pad0 = hand.pads(hand.joint_offset.new_zeros(hand.n_joints)).position[f].detach().cpu().numpy()
    u_palm = pad0 - c_palm
    u_palm = u_palm - (u_palm @ a_palm) * a_palm
    if np.linalg.norm(u_palm) < 1e-6:
        u_palm = frame_from_z(a_palm)[:, 0]
    u_palm /= np.linalg.norm(u_palm)
    B_palm = np.stack([a_palm, u_palm, np.cross(a_palm, u_palm)], axis=1)
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        a = -nrm[i]
        u = fp - pts[i]
        u = u - (u @ a) * a
        if np.linalg.norm(u) < 1e-6:
            u = frame_from_z(a)[:, 0]
        u /= np.linalg.norm(u)
        R = np.stack([a, u, np.cross(a, u)], axis=1) @ B_palm.T
        T[i, :3, :3] = R
        T[i, :3, 3] = pts[i] + hand.meta.palm.standoff * nrm[i] - R @ c_palm
    chain = hand.finger_joints[finger]
    lo, hi = hand.q_lower.detach().cpu().numpy(), hand.q_upper.detach().cpu().numpy()
    mid = 0.5 * (lo + hi)
    q = np.clip(np.zeros(hand.n_joints), lo, hi)
    q[chain] = mid[chain]
    coupling = hand.coupling.detach().cpu().numpy()
    dof_idx = [k for k in range(hand.n_dof) if np.any(coupling[chain, k] != 0)]
    dofs = hand.dofs_from_joints(hand.q_lower.new_tensor(q)).detach().cpu().numpy()[dof_idx]

    vertices = np.asarray(obj.mesh.vertices, dtype=np.float64)
    vertex_score = interpolate_to_vertices(vertices, pts, score_normalised, 6)
    reach = ReachMap(
        reachable=reachable,
        outcome=outcome,
        outcome_counts=outcome_counts,
        score=score,
        score_normalised=score_normalised,
        vertex_score=vertex_score,
        T_object_palm=T,
        finger_dofs=np.tile(dofs, (n, 1)),
        finger_joints=np.tile(mid[chain], (n, 1)),
        position_error=np.where(reachable, rng.uniform(0, 0.002, n), rng.uniform(0.005, 0.05, n)),
        angle_error=np.where(reachable, rng.uniform(0, 0.1, n), rng.uniform(0.2, 1.0, n)),
        penetration=np.zeros(n),
        pad_offset=np.zeros(n),
        meeting_point=np.tile(obj.functional_point, (n, 1)),
        finger=finger,
        dof_names=[hand.dof_names[k] for k in dof_idx],
        joint_names=[hand.joint_names[j] for j in chain],
        trials=trials,
        p99=p99,
        reachable_fraction=float(reachable.mean()),
        object_name=obj.name,
        hand_name=hand.name,
    )

    best = int(np.argmax(np.where(reachable, score_normalised * np.exp(-d / diag), -1.0)))
    region = reachable & (np.linalg.norm(pts - pts[best], axis=1) < 0.15 * diag)
    labels = np.where(region, 0, np.where(reachable, 1, -1)).astype(np.int32)
    point_refined = np.where(region, score_normalised, 0.0)
    sizes = [int(region.sum()), int((labels == 1).sum())]
    means = [float(score_normalised[labels == k].mean()) if sizes[k] else 0.0 for k in range(2)]
    heatmap = Heatmap(
        point_score=score_normalised,
        point_refined=point_refined,
        labels=labels,
        region=region,
        vertex_score=vertex_score,
        vertex_refined=interpolate_to_vertices(vertices, pts, point_refined, 6),
        selected=0,
        cluster_sizes=sizes,
        cluster_mean_scores=means,
        clustered=True,
        object_name=obj.name,
        hand_name=hand.name,
        finger=finger,
    )
    return reach, heatmap
