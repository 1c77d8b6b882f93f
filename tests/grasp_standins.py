"""Stand-in plan results (Grasps) built from known posed hands, for figure and recording tests.

Not the method: each grasp is a palm placement of a (stand-in) reach result with the functional
finger at the placement's joints and every other joint closed part-way; energies, metrics and the
annealing traces are random but self-consistent in shape, so what a figure or a recording shows
can be checked against known poses and values.
"""

from __future__ import annotations

import numpy as np
import torch

from pipeline.posed_hand import hand_joint_values
from stages.artifacts import Grasps, ReachMap
from stages.hand_model import HandModel
from stages.object_model import ObjectModel


def standin_grasps(
    obj: ObjectModel,
    hand: HandModel,
    reach: ReachMap,
    *,
    attempts: int = 2,
    best_k: int = 3,
    chains: int = 5,
    trace_points: int = 12,
    closing: float = 0.4,
    seed: int = 0,
) -> Grasps:
    """Grasps at the best reachable placements of ``reach`` (``attempts * best_k`` rows).

    The rows sit at spread-out placements among the best reachable points (farthest-point picks
    among the best ``3 * attempts * best_k`` by normalised score, from the best): the palm at
    ``reach.T_object_palm`` and joints from :func:`pipeline.posed_hand.hand_joint_values`, the joints
    off the functional chain at ``closing`` of their range. Row ``best_k`` (attempt 1's first) is
    the only functional grasp (``success``), so it is :meth:`Grasps.best_index`; row 2 has its pad
    on the part but no force closure. ``trace_energy`` (A, C, P) are decaying
    random walks; chain ``c`` has NaN over its first ``c % 3`` traced rounds (no legal state yet).
    """
    rng = np.random.default_rng(seed)
    g = attempts * best_k
    reachable = np.nonzero(reach.reachable)[0]
    order = reachable[np.argsort(-reach.score_normalised[reachable], kind="stable")]
    if len(order) < g:
        raise ValueError(f"{len(order)} reachable points: need {g} for the stand-in grasps")
    # Spread out: farthest-point picks among the best 3g placements, starting at the best.
    pool = order[: 3 * g]
    centre = np.asarray(reach.T_object_palm)[pool, :3, 3]
    picked = [0]
    while len(picked) < g:
        d = np.min(np.linalg.norm(centre[:, None] - centre[picked][None], axis=2), axis=1)
        picked.append(int(np.argmax(d)))
    rows = pool[picked]
    lo, hi = hand.q_lower.numpy(), hand.q_upper.numpy()
    chain = set(reach.joint_names)
    joints = []
    for i in rows:
        q = hand_joint_values(hand, reach, int(i))
        for j, name in enumerate(hand.joint_names):
            if name not in chain:
                q[j] = lo[j] + closing * (hi[j] - lo[j])
        joints.append(q)
    q_all = np.array(joints)
    dofs = hand.dofs_from_joints(torch.as_tensor(q_all)).numpy()
    eigen = hand.eigen_from_dofs(torch.as_tensor(dofs)).numpy()
    contact, functional, palm = rng.uniform(5, 20, g), rng.uniform(0, 10, g), rng.uniform(0, 10, g)
    energy = 0.75 * contact + 0.2 * functional + 0.05 * palm
    success = np.zeros(g, dtype=bool)
    success[min(best_k, g - 1)] = True
    functional_ok = success.copy()
    functional_ok[2] = True
    force_closure = success.copy()
    attempt = np.repeat(np.arange(attempts), best_k)
    rank = np.tile(np.arange(best_k), attempts)
    rounds = np.arange(trace_points) * 7 + 1
    walk = 40.0 * np.exp(-np.arange(trace_points) / 4.0) + rng.normal(0, 0.5, (attempts, chains, trace_points))
    trace = walk.astype(np.float32)
    for c in range(chains):
        trace[:, c, : c % 3] = np.nan
    return Grasps(
        T_object_palm=np.asarray(reach.T_object_palm[rows], dtype=np.float64),
        joints=q_all,
        dofs=dofs,
        eigen=eigen,
        energy=energy,
        energy_contact=contact,
        energy_functional=functional,
        energy_palm=palm,
        energy_planned=energy + 0.1,
        step_found=rng.integers(30000, 70000, g),
        functional_distance=np.where(functional_ok, 0.002, 0.012),
        functional_angle=np.where(functional_ok, 0.2, 0.9),
        penetration=np.full(g, 0.0008),
        contact_count=np.full(g, 7),
        epsilon=np.where(force_closure, 0.12, 0.0),
        volume=np.where(force_closure, 0.01, 0.0),
        epsilon_holding=np.where(force_closure, 0.08, 0.0),
        volume_holding=np.where(force_closure, 0.005, 0.0),
        functional_ok=functional_ok,
        force_closure=force_closure,
        success=success,
        attempt=attempt,
        rank=rank,
        attempt_success=np.array([bool(success[attempt == a][0]) for a in range(attempts)]),
        trace_energy=trace,
        trace_round=rounds,
        joint_names=list(hand.joint_names),
        dof_names=list(hand.dof_names),
        eigen_names=[f"eigen{k}" for k in range(eigen.shape[1])],
        variable_names=["x", "y", "z", "theta", "phi", "alpha"],
        finger=reach.finger,
        object_name=obj.name,
        object_hash="standin",
        hand_name=hand.name,
        weights={"alpha": 0.75, "beta": 0.2, "gamma": 0.05},
        attempts=attempts,
        extra_attempts=0,
        chains=chains,
        steps=490,
        legal_steps=280,
        seeded=True,
        free_functional_finger=True,
        legal_fraction=0.5,
        seconds_annealing=1.0,
        seconds_per_attempt=0.5,
    )
