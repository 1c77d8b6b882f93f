"""The plan stage: functional eigengrasp planning (paper, section V), GraspIt's planner batched in torch.

Search space (GraspIt's axis-angle space, 6 + N variables, plus F optional ones):

- Tx, Ty, Tz: the palm body's origin relative to the object's bounding-box centre, metres,
  GraspIt's ranges and jumps ((-0.25, 0.25), (-0.25, 0.25), (-0.25, 0.35); jump 0.15);
- theta (0, pi, jump pi/5), phi (-pi, pi, jump pi/2, circular), alpha (0, pi, jump pi/2): the
  palm's rotation in the object frame, by alpha about the axis of polar angle theta and
  azimuth phi;
- the N eigengrasp amplitudes of the hand (``dof = origin + E^T a``, clamped to the DOF
  limits): each ranges over the amplitudes that move some DOF within its limits, with jump a
  quarter of the range (GraspIt's (-4, 4) with jump 2);
- with ``free_functional_finger`` (default on), the F DOF that drive only the functional
  finger are variables of their own (range their limits, jump a quarter of it) instead of
  following the eigengrasps: the functional finger must sit on the trigger or button while
  the synergies close the others. Off, the space is the paper's 6 + N. With
  ``track_functional`` iterations (default 3) of the reach stage's pad IK per evaluated
  state, those variables follow the palm so the pad stays on the part where the palm allows
  (:class:`FunctionalTracker`).

Energy (:mod:`stages.grasp_energy`): E = alpha E_c + beta E_f + gamma E_p over the holding
contacts (palm and the non-functional fingers), the functional finger's pad-link contacts
against the functional part, and the palm against the refined heatmap.

Legality (GraspIt: collision-free): every collision sphere of the hand penetrates the
object's signed distance grid by at most ``penetration_tolerance``, and no two spheres of
different fingers overlap by more than it (self-collision; the palm against its own fingers
is left to the joint limits). Illegal neighbours are redrawn and the chain's counter does
not advance (:func:`stages.annealing.run_chains`).

An *attempt* is one planner run: ``chains`` chains advanced together in one tensor program
(several attempts run batched in the same program), each with GraspIt's best list; every
``resample_every`` rounds the worse half of an attempt's chains restart from states of its
better half (0: independent chains). The ``finish_k`` best distinct states of the attempt
(GraspIt's distance rule) are finished GraspIt-style: the hand approaches along its palm
normal until the palm touches (:func:`approach_to_contact`), the functional finger is
re-solved onto the part where it is off it (:func:`refine_functional_finger`), and the
other fingers close onto the object until contact (:func:`stages.autograsp.close_fingers`, each DOF
stopping when a link it moves touches, as in GraspIt). A
finished grasp that is functional but whose holding contacts lack force closure is then re-closed
from ``holding_retries`` perturbed holding postures (the DOF that do not drive the functional
finger, each moved by up to ``retry_spread`` rad; :func:`retry_holding`), unless its attempt already
has a functional grasp; the variant with the largest holding epsilon replaces it. Grasps still without
closure are then re-grasped palm first from ``palm_first_retries`` palm poses (:func:`retry_palm_first`):
the holding fingers open, the palm moves along its approach axis onto the object, the functional
finger is re-solved onto the part with the palm's roll free, and the holding fingers close again (the
Barrett's usual miss is its fingertips touching with the palm a centimetre or more off). This goes beyond
GraspIt, whose auto-grasp closes once from the annealed posture: the annealer's contact energy
rewards contacts on the surface, not their opposition, so a low-energy posture can miss closure by
a few degrees of one finger (measured on the spray and drill: holding epsilon 0 with palm, middle,
ring and thumb all touching).
Chains start, with ``seed_from_reach`` (default on), at the reach stage's palm placements
(and functional-finger configurations) of the refined region, drawn in proportion to their
score; otherwise at palm placements on approach points drawn uniformly over the whole
object (random roll, the eigengrasp origin), as a GraspIt user starts with the hand near
the object.

A grasp is a **functional grasp** (``success``) when

- the functional finger's pad (its segment, ``pad.span``) is within ``functional_distance``
  (5 mm) of the functional part's surface samples and its outward normal within
  ``functional_angle_deg`` (30 degrees) of t (``functional_ok``);
- no collision sphere penetrates the object, and no two fingers' spheres each other, deeper than
  ``max_penetration`` (2 mm); and
- the holding contacts give force closure: the contacts after closing (collision spheres
  within ``contact_distance`` of the surface, one per link and ``CONTACT_CELL`` cube,
  :mod:`stages.grasp_contacts`) of the palm and the other fingers have a positive
  Ferrari-Canny epsilon (friction ``friction``, by default the object's, ``cone_edges``-edge
  cones).

An attempt keeps ``best_k`` grasps: with ``rank = verified`` (default) its functional grasps
first, each group by energy after closing; with ``rank = energy`` by energy alone (the
paper: the lowest-energy grasp is the attempt's result). Row ``rank == 0`` of each attempt
is its result. When no attempt's result is a functional grasp, ``extra_attempts`` more attempts
run once (batched, from the same random stream) and join the output, so that a default run (one
attempt) of a pair whose attempts succeed only sometimes still ends with a functional grasp; the
output's ``attempts`` counts them all, and the consistency table sets it to 0 (fixed attempts).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial.transform import Rotation

from stages.annealing import (
    ChainResult,
    Schedule,
    SearchVariables,
    run_chains,
    select_distinct,
)
from stages.artifacts import ApproachSamples, Grasps, Heatmap, ReachMap
from stages.autograsp import close_fingers, closing_dofs
from stages.errors import ConfigError, StageInputError
from stages.grasp_contacts import sphere_contacts
from stages.grasp_energy import (
    EnergyWeights,
    PalmEnergyParams,
    contact_energy,
    functional_energy,
    hybrid_energy,
    palm_energy,
)
from stages.grasp_quality import epsilon_volume
from stages.hand_model import HandModel
from stages.kinematics import MATMUL_BATCH, BodyPoses
from stages.object_geometry import SDFGrid
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown
from stages.reach import (
    FingerChain,
    ReachParams,
    palm_placements,
    penetration_depth,
    roll_about_approach,
    solve_pad_ik,
)
from stages.tracing import TracedBatch

#: GraspIt's axis-angle position space: (min, max, jump), metres and radians, and circularity.
TRANSLATION_SPACE = ((-0.25, 0.25, 0.15), (-0.25, 0.25, 0.15), (-0.25, 0.35, 0.15))
ROTATION_SPACE = ((0.0, math.pi, math.pi / 5), (-math.pi, math.pi, math.pi / 2), (0.0, math.pi, math.pi / 2))
ROTATION_CIRCULAR = (False, True, False)
#: Posture variables jump a quarter of their range (GraspIt's eigengrasp (-4, 4) with jump 2).
POSTURE_JUMP_FRACTION = 0.25
#: Points along the pad's span at which the functional contact distance is measured.
PAD_SAMPLES = 7
#: Orders of an attempt's finished grasps (PlanParams.rank).
RANKINGS = ("energy", "verified")
#: Step of the approach to contact, metres.
APPROACH_STEP = 0.0005
#: Conservative-advancement steps of the palm-first approach (each closes a tilted gap by a constant fraction).
PALM_FIRST_ITERATIONS = 40


@dataclass(frozen=True)
class PlanParams:
    """Parameters of the plan stage (config group ``plan``).

    Attributes:
        steps: annealing length in GraspIt's step count (the paper: 70,000, i.e. 40,000 legal
            steps from the counter's start at 30,000); fewer compress the same temperature span
            (:class:`stages.annealing.Schedule`).
        chains: chains per attempt, advanced together (GraspIt: 1).
        attempts: planner attempts, run batched (each returns its own grasps).
        extra_attempts: when no attempt's result is a functional grasp, this many more attempts run once,
            batched, and join the output (0: off; the consistency table and the benchmarks count fixed
            attempts, as the paper, with 0).
        best_k: distinct grasps returned per attempt.
        finish_k: distinct best states finished (auto-grasp and metrics) per attempt, at least best_k.
        rank: ``energy``: an attempt's grasps by energy after closing (the paper: the lowest-energy
            grasp is the attempt's result); ``verified``: its functional grasps first (the planner
            checks its finished candidates), then by energy.
        best_list: best-list length per chain (GraspIt: 20).
        candidates: neighbours drawn per chain and round (GraspIt's redraws, batched).
        round_factor: round budget in units of the schedule's legal steps per chain.
        resample_every: rounds between resampling of each attempt's chains (0: independent chains,
            as GraspIt's); see :func:`stages.annealing.run_chains`.
        distinct_distance: GraspIt's distinctness distance, max(|dt| / object radius, 0.5 |d angle| / pi).
        weights: {alpha, beta, gamma}, or None for the hand's (the paper's per-hand weights).
        omega, max_energy, palm_score_gain: palm energy (:class:`stages.grasp_energy.PalmEnergyParams`).
        penetration_tolerance: collision-sphere depth allowed while planning, metres.
        self_collision: check spheres of different fingers against each other.
        seed_from_reach: start chains at the reach stage's placements in the refined region.
        free_functional_finger: the functional finger's own DOF are search variables.
        refine_functional: before closing, re-solve the functional finger onto the part where it is
            off it (:func:`refine_functional_finger`).
        track_functional: pad IK iterations per evaluated state that hold the free functional finger on
            the part while the palm moves (:class:`FunctionalTracker`; 0: off, the finger is annealed).
        approach_distance: before closing, the hand moves along its approach axis up to this far, metres,
            until the palm touches (:func:`approach_to_contact`; 0: off).
        close_step: auto-grasp closing step, radians. touch: auto-grasp contact distance, metres.
        contact_distance: after closing, a collision sphere within this distance of the surface is a contact, metres.
        friction: Coulomb coefficient of the epsilon/volume metrics; None: the object's (its spec's
            ``friction``, which the simulation uses too). cone_edges: friction-cone edges.
        functional_distance: pad to functional part for a functional grasp, metres.
        functional_angle_deg: pad normal to t for a functional grasp, degrees.
        max_penetration: deepest sphere penetration of a functional grasp, metres.
        holding_retries: finished grasps that are functional but whose holding contacts lack force
            closure are re-closed from this many perturbed holding postures (0: off); see
            :func:`retry_holding`.
        retry_spread: half-width of the uniform perturbation of each holding DOF, radians.
        retry_shift: half of the retries also move the palm by up to this far along each palm axis
            (metres) and turn it by up to ten times as many radians about each, the functional finger
            re-solved onto the part (0: the palm stays).
        palm_first_retries: functional grasps still without holding force closure after those retries are
            re-grasped palm first from this many palm poses (0: off); see :func:`retry_palm_first`.
        palm_first_distance: how far the palm may move along its approach axis until it touches, metres.
        palm_first_shift: all but the first palm-first retry start from the palm moved by up to this far
            along each palm axis (metres) and turned by up to ten times as many radians about each.
        palm_first_near: attempts still without a functional grasp after the palm-first retries also
            re-grasp palm first (``palm_first_retries`` variants each, so off when that is 0) their other
            grasps whose pad ends within this far of the functional part (at any angle), metres (0: off);
            see :func:`rescue_targets`.
    """

    steps: int = 490
    chains: int = 24
    attempts: int = 1
    extra_attempts: int = 4
    best_k: int = 5
    finish_k: int = 8
    rank: str = "verified"
    best_list: int = 20
    candidates: int = 3
    round_factor: float = 2.0
    resample_every: int = 20
    distinct_distance: float = 0.2
    weights: dict[str, float] | None = None
    omega: float = 0.1
    max_energy: float = 1000.0
    palm_score_gain: float = 10.0
    penetration_tolerance: float = 0.0015
    self_collision: bool = True
    seed_from_reach: bool = True
    free_functional_finger: bool = True
    refine_functional: bool = True
    track_functional: int = 3
    approach_distance: float = 0.01
    close_step: float = 0.01
    touch: float = 0.0002
    contact_distance: float = 0.002
    friction: float | None = None
    cone_edges: int = 8
    functional_distance: float = 0.005
    functional_angle_deg: float = 30.0
    max_penetration: float = 0.002
    holding_retries: int = 16
    retry_spread: float = 0.3
    retry_shift: float = 0.004
    palm_first_retries: int = 16
    palm_first_distance: float = 0.04
    palm_first_shift: float = 0.008
    palm_first_near: float = 0.02

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> PlanParams:
        """Validated parameters from the ``plan`` config group.

        Raises:
            ConfigError: a value missing, of the wrong type or out of range (one line).
        """
        p = "plan"
        reject_unknown(cfg, set(cls.__dataclass_fields__), p)

        def flag(key: str) -> bool:
            v = cfg.get(key)
            if not isinstance(v, bool):
                raise ConfigError(f"plan.{key} = {v!r}: expected true or false")
            return v

        rank = cfg.get("rank")
        if rank not in RANKINGS:
            raise ConfigError(f"plan.rank = {rank!r}: expected one of {list(RANKINGS)}")
        weights = cfg.get("weights")
        if weights is not None:
            weights = EnergyWeights.from_mapping(weights, "plan.weights").__dict__
        params = cls(
            steps=get_int(cfg, "steps", p, minimum=10),
            chains=get_int(cfg, "chains", p, minimum=1),
            attempts=get_int(cfg, "attempts", p, minimum=1),
            extra_attempts=get_int(cfg, "extra_attempts", p, minimum=0),
            best_k=get_int(cfg, "best_k", p, minimum=1),
            finish_k=get_int(cfg, "finish_k", p, minimum=1),
            rank=rank,
            best_list=get_int(cfg, "best_list", p, minimum=1),
            candidates=get_int(cfg, "candidates", p, minimum=1),
            round_factor=get_float(cfg, "round_factor", p, minimum=1.0, maximum=100.0),
            resample_every=get_int(cfg, "resample_every", p, minimum=0),
            distinct_distance=get_float(cfg, "distinct_distance", p, minimum=0.0, maximum=10.0),
            weights=weights,
            omega=get_float(cfg, "omega", p, minimum=0.0, maximum=1.0),
            max_energy=get_float(cfg, "max_energy", p, minimum=0.0, strict=True),
            palm_score_gain=get_float(cfg, "palm_score_gain", p, minimum=0.0),
            penetration_tolerance=get_float(cfg, "penetration_tolerance", p, minimum=0.0, maximum=0.05),
            self_collision=flag("self_collision"),
            seed_from_reach=flag("seed_from_reach"),
            free_functional_finger=flag("free_functional_finger"),
            refine_functional=flag("refine_functional"),
            track_functional=get_int(cfg, "track_functional", p, minimum=0),
            approach_distance=get_float(cfg, "approach_distance", p, minimum=0.0, maximum=0.1),
            close_step=get_float(cfg, "close_step", p, minimum=0.0, maximum=0.5, strict=True),
            touch=get_float(cfg, "touch", p, minimum=0.0, maximum=0.01),
            contact_distance=get_float(cfg, "contact_distance", p, minimum=0.0, maximum=0.05),
            friction=None if cfg.get("friction") is None else get_float(cfg, "friction", p, minimum=0.0, maximum=10.0),
            cone_edges=get_int(cfg, "cone_edges", p, minimum=3),
            functional_distance=get_float(cfg, "functional_distance", p, minimum=0.0, maximum=0.1, strict=True),
            functional_angle_deg=get_float(cfg, "functional_angle_deg", p, minimum=0.0, maximum=180.0, strict=True),
            max_penetration=get_float(cfg, "max_penetration", p, minimum=0.0, maximum=0.05),
            holding_retries=get_int(cfg, "holding_retries", p, minimum=0),
            retry_spread=get_float(cfg, "retry_spread", p, minimum=0.0, maximum=math.pi),
            retry_shift=get_float(cfg, "retry_shift", p, minimum=0.0, maximum=0.05),
            palm_first_retries=get_int(cfg, "palm_first_retries", p, minimum=0),
            palm_first_distance=get_float(cfg, "palm_first_distance", p, minimum=0.0, maximum=0.1),
            palm_first_shift=get_float(cfg, "palm_first_shift", p, minimum=0.0, maximum=0.05),
            palm_first_near=get_float(cfg, "palm_first_near", p, minimum=0.0, maximum=0.1),
        )
        return params

    def energy_weights(self, hand: HandModel) -> EnergyWeights:
        """The blend weights: ``weights`` or the hand's metadata defaults (validated)."""
        if self.weights is not None:
            return EnergyWeights.from_mapping(self.weights, "plan.weights")
        if not hand.meta.energy_weights:
            raise ConfigError(
                f"plan.weights = null but hand {hand.name!r} has no energy_weights in its metadata: "
                "set plan.weights={alpha:..,beta:..,gamma:..}"
            )
        return EnergyWeights.from_mapping(hand.meta.energy_weights, f"{hand.meta.path.name}: energy_weights")

    @property
    def schedule(self) -> Schedule:
        return Schedule(steps=self.steps)


# --- the search space -----------------------------------------------------------------------


def rotation_from_axis_angle(theta: torch.Tensor, phi: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) by ``alpha`` about the unit axis of polar angle ``theta`` and azimuth ``phi``."""
    st = torch.sin(theta)
    axis = torch.stack([st * torch.cos(phi), st * torch.sin(phi), torch.cos(theta)], dim=-1)
    x, y, z = axis.unbind(-1)
    c, s = torch.cos(alpha), torch.sin(alpha)
    v = 1.0 - c
    rows = (
        (c + x * x * v, x * y * v - z * s, x * z * v + y * s),
        (y * x * v + z * s, c + y * y * v, y * z * v - x * s),
        (z * x * v - y * s, z * y * v + x * s, c + z * z * v),
    )
    return torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)


def axis_angle_from_rotation(R: np.ndarray) -> np.ndarray:
    """(theta, phi, alpha) (..., 3) of rotations ``R`` (..., 3, 3): alpha in [0, pi], theta in [0, pi]."""
    shape = R.shape[:-2]
    rotvec = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec()
    alpha = np.linalg.norm(rotvec, axis=-1)
    axis = np.where(alpha[:, None] > 1e-12, rotvec / np.maximum(alpha, 1e-12)[:, None], [0.0, 0.0, 1.0])
    theta = np.arccos(np.clip(axis[:, 2], -1.0, 1.0))
    phi = np.arctan2(axis[:, 1], axis[:, 0])
    return np.stack([theta, phi, alpha], axis=-1).reshape(*shape, 3)


def _quaternion(theta: torch.Tensor, phi: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    st, h = torch.sin(theta), 0.5 * alpha
    axis = torch.stack([st * torch.cos(phi), st * torch.sin(phi), torch.cos(theta)], dim=-1)
    return torch.cat([torch.cos(h).unsqueeze(-1), torch.sin(h).unsqueeze(-1) * axis], dim=-1)


def state_distance(a: torch.Tensor, b: torch.Tensor, object_radius: float) -> torch.Tensor:
    """GraspIt's state distance ``max(|dt| / object radius, 0.5 |d angle| / pi)`` of states (..., D), broadcast."""
    dt = torch.linalg.norm(a[..., :3] - b[..., :3], dim=-1) / object_radius
    qa, qb = _quaternion(a[..., 3], a[..., 4], a[..., 5]), _quaternion(b[..., 3], b[..., 4], b[..., 5])
    angle = 2.0 * torch.arccos(torch.clamp((qa * qb).sum(-1).abs(), max=1.0))
    return torch.maximum(dt, 0.5 * angle / math.pi)


def eigen_ranges(hand: HandModel) -> tuple[torch.Tensor, torch.Tensor]:
    """Amplitude ranges (n_eigen,) each: the amplitudes over which some DOF of the eigengrasp moves within its limits.

    Beyond them every DOF of the eigengrasp is clamped at a limit and the amplitude changes nothing.
    """
    E, o = hand.eigen_basis, hand.eigen_origin
    lo_a = (hand.a_lower - o) / torch.where(E.abs() > 1e-12, E, torch.nan)
    hi_a = (hand.a_upper - o) / torch.where(E.abs() > 1e-12, E, torch.nan)
    lo = torch.minimum(lo_a, hi_a).nan_to_num(nan=math.inf).amin(dim=1)
    hi = torch.maximum(lo_a, hi_a).nan_to_num(nan=-math.inf).amax(dim=1)
    return lo, hi


def own_dofs(hand: HandModel, finger: str) -> list[int]:
    """Indices of the DOF that drive joints of ``finger`` only (shared DOF such as the Barrett spread excluded)."""
    chain = set(hand.finger_joints[finger])
    out = []
    for d in range(hand.n_dof):
        driven = set(torch.nonzero(hand.coupling[:, d]).flatten().tolist())
        if driven and driven <= chain:
            out.append(d)
    return out


@dataclass(frozen=True)
class GraspSpace:
    """The planner's variables and their map to hand states.

    Attributes:
        hand: the hand (its dtype and device are the space's).
        center: (3,) object bounding-box centre, metres: the origin of Tx, Ty, Tz.
        finger_dofs: DOF indices set by the free functional-finger variables (empty when off).
        variables: the D = 6 + N (+ F) search variables.
    """

    hand: HandModel
    center: torch.Tensor
    finger_dofs: list[int]
    variables: SearchVariables

    @classmethod
    def build(cls, hand: HandModel, center: np.ndarray, finger: str, free_finger: bool) -> GraspSpace:
        dt, dev = hand.dtype, hand.device
        names = ["Tx", "Ty", "Tz", "theta", "phi", "alpha"]
        lo = [s[0] for s in TRANSLATION_SPACE] + [s[0] for s in ROTATION_SPACE]
        hi = [s[1] for s in TRANSLATION_SPACE] + [s[1] for s in ROTATION_SPACE]
        jump = [s[2] for s in TRANSLATION_SPACE] + [s[2] for s in ROTATION_SPACE]
        circ = [False, False, False, *ROTATION_CIRCULAR]
        e_lo, e_hi = eigen_ranges(hand)
        for k, name in enumerate(hand.eigen_names):
            names.append(f"eigen:{name}")
            lo.append(float(e_lo[k]))
            hi.append(float(e_hi[k]))
            jump.append(POSTURE_JUMP_FRACTION * float(e_hi[k] - e_lo[k]))
            circ.append(False)
        dofs = own_dofs(hand, finger) if free_finger else []
        for d in dofs:
            names.append(f"dof:{hand.dof_names[d]}")
            lo.append(float(hand.a_lower[d]))
            hi.append(float(hand.a_upper[d]))
            jump.append(POSTURE_JUMP_FRACTION * float(hand.a_upper[d] - hand.a_lower[d]))
            circ.append(False)
        t = lambda v: torch.tensor(v, dtype=dt, device=dev)  # noqa: E731
        variables = SearchVariables(tuple(names), t(lo), t(hi), t(jump), torch.tensor(circ, device=dev))
        return cls(hand, t(np.asarray(center, dtype=np.float64)), dofs, variables)

    @property
    def n_eigen(self) -> int:
        return len(self.hand.eigen_names)

    def with_hand(self, hand: HandModel) -> GraspSpace:
        """The same space over another copy of the hand (e.g. another dtype)."""
        v = self.variables
        conv = lambda x: x.to(dtype=hand.dtype, device=hand.device)  # noqa: E731
        variables = SearchVariables(v.names, conv(v.lower), conv(v.upper), conv(v.jump), v.circular.to(hand.device))
        return GraspSpace(hand, conv(self.center), self.finger_dofs, variables)

    def decode(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """States (B, D) -> palm poses T_object_palm (B, 4, 4), DOF (B, n_dof) and joints (B, n_joints)."""
        hand = self.hand
        x = x.to(hand.dtype)
        B = x.shape[0]
        T = torch.zeros(B, 4, 4, dtype=hand.dtype, device=hand.device)
        T[:, :3, :3] = rotation_from_axis_angle(x[:, 3], x[:, 4], x[:, 5])
        T[:, :3, 3] = x[:, :3] + self.center
        T[:, 3, 3] = 1.0
        a = hand.dofs_from_eigen(x[:, 6 : 6 + self.n_eigen])
        if self.finger_dofs:
            a = a.clone()
            a[:, self.finger_dofs] = x[:, 6 + self.n_eigen :]
        q = hand.clamp_joints(hand.joints_from_dofs(a))
        return T, a, q

    def encode(self, T_object_palm: np.ndarray, dofs: np.ndarray) -> torch.Tensor:
        """States (B, D) of palm poses (B, 4, 4) and DOF values (B, n_dof), clamped into the ranges."""
        hand, v = self.hand, self.variables
        trans = T_object_palm[:, :3, 3] - self.center.cpu().numpy()
        rot = axis_angle_from_rotation(T_object_palm[:, :3, :3])
        a = torch.as_tensor(dofs, dtype=hand.dtype, device=hand.device)
        # Amplitudes: least squares over the DOF the eigengrasps drive (not the free finger's).
        rest = [d for d in range(hand.n_dof) if d not in self.finger_dofs]
        E = hand.eigen_basis[:, rest]
        e = (a[:, rest] - hand.eigen_origin[rest]) @ torch.linalg.pinv(E)
        parts = [torch.as_tensor(np.concatenate([trans, rot], axis=1), dtype=hand.dtype, device=hand.device), e]
        if self.finger_dofs:
            parts.append(a[:, self.finger_dofs])
        x = torch.cat(parts, dim=1)
        return torch.maximum(torch.minimum(x, v.upper), v.lower)


# --- legality and energy ----------------------------------------------------------------------


class Collider:
    """Collision spheres against the object's SDF grid and against other fingers' spheres.

    The grid is sampled with ``grid_sample`` (trilinear, the same interpolant as
    :class:`stages.object_geometry.SDFGrid` inside the grid; outside it, the border value,
    which is at least the grid margin, so no collision is ever reported there wrongly).
    """

    def __init__(self, hand: HandModel, samples: ApproachSamples, self_collision: bool) -> None:
        dt, dev = hand.dtype, hand.device
        values = torch.as_tensor(np.asarray(samples.sdf_values), dtype=dt, device=dev)
        self.grid = values.permute(2, 1, 0).contiguous()[None, None]  # (1, 1, z, y, x)
        self.origin = torch.as_tensor(samples.sdf_origin, dtype=dt, device=dev)
        self.extent = float(samples.sdf_spacing) * (torch.as_tensor(values.shape, dtype=dt, device=dev) - 1)
        self.radius = hand.sphere_radius
        finger_of_sphere = hand.sphere_fingers()
        self.finger_of_sphere = finger_of_sphere
        self.finger_spheres = hand.self_collision_spheres()
        # Finger against finger in blocks: each finger's self-collision spheres (padded to one count by
        # repeating its last, which leaves every maximum), and each pair of fingers once.
        fs = finger_of_sphere[self.finger_spheres]
        groups = [self.finger_spheres[fs == f] for f in torch.unique(fs).tolist()]
        self.pairs = None
        if self_collision and len(groups) > 1:
            n = max(len(g) for g in groups)
            self.blocks = torch.stack([torch.cat([g, g[-1:].expand(n - len(g))]) for g in groups])  # (F, n)
            self.pairs = torch.triu_indices(len(groups), len(groups), offset=1, device=dev)  # (2, P)
            r = self.radius[self.blocks]
            self.radius_sum = r[self.pairs[0]].unsqueeze(-1) + r[self.pairs[1]].unsqueeze(-2)  # (P, n, n)
            s = self.blocks.flatten()
            self.block_body, self.block_center = hand.sphere_body[s], hand.sphere_center[s]
        self.hand = hand

    def distance(self, x: torch.Tensor) -> torch.Tensor:
        """Signed distance (...,) of points (..., 3), metres (no gradient)."""
        shape = x.shape[:-1]
        u = (x.reshape(-1, 3) - self.origin) / self.extent * 2.0 - 1.0
        d = F.grid_sample(self.grid, u.view(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border", align_corners=True)
        return d.reshape(shape)

    def penetration(self, poses: BodyPoses) -> torch.Tensor:
        """Deepest sphere penetration into the object (B,), metres (<= 0: free)."""
        centers = poses.transform_points(self.hand.sphere_body, self.hand.sphere_center)
        return (self.radius - self.distance(centers)).amax(dim=-1)

    def self_overlap(self, poses: BodyPoses) -> torch.Tensor:
        """Deepest overlap (B,) of spheres of different fingers, metres (<= 0: free); 0 when off."""
        B = poses.p.shape[0]
        if self.pairs is None:
            return torch.zeros(B, dtype=poses.p.dtype, device=poses.p.device)
        F, n = self.blocks.shape
        c = poses.transform_points(self.block_body, self.block_center).view(B, F, n, 3)
        a, b = c[:, self.pairs[0]].reshape(-1, n, 3), c[:, self.pairs[1]].reshape(-1, n, 3)
        d = torch.cdist(a, b).view(B, -1, n, n)
        return (self.radius_sum - d).amax(dim=(-3, -2, -1))


@dataclass(frozen=True)
class EnergyTerms:
    """Energies of a batch of hand states (B,) each, mm equivalents, and legality."""

    energy: torch.Tensor
    contact: torch.Tensor
    functional: torch.Tensor
    palm: torch.Tensor
    penetration: torch.Tensor
    self_overlap: torch.Tensor


class GraspEnergy:
    """The hybrid energy and legality of hand states (joints q and palm poses T) on one object."""

    def __init__(
        self,
        hand: HandModel,
        samples: ApproachSamples,
        heat_scores: np.ndarray,
        finger: str,
        weights: EnergyWeights,
        palm: PalmEnergyParams,
        self_collision: bool,
    ) -> None:
        dt, dev = hand.dtype, hand.device
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=dt, device=dev)  # noqa: E731
        self.hand, self.weights, self.palm = hand, weights, palm
        self.sdf = SDFGrid(samples.sdf_values, samples.sdf_origin, samples.sdf_spacing, device=dev, dtype=dt)
        self.collider = Collider(hand, samples, self_collision)
        f = hand.finger_index(finger)
        self.holding = hand.contact_finger != f
        self.functional = hand.contact_body == hand.pad_body[f]
        self.holding_spheres = self.collider.finger_of_sphere != f
        part = np.asarray(samples.surface_functional, dtype=bool)
        self.part_points, self.part_normals = t(samples.surface_points[part]), t(samples.surface_normals[part])
        self.heat_points, self.heat_scores = t(samples.points), t(heat_scores)

    def __call__(self, q: torch.Tensor, T_object_palm: torch.Tensor) -> EnergyTerms:
        hand = self.hand
        poses = hand.forward(q, T_object_palm)
        pos = poses.transform_points(hand.contact_body, hand.contact_point)
        nrm = poses.rotate_vectors(hand.contact_body, hand.contact_normal)
        ec = contact_energy(pos, nrm, self.sdf, self.holding)
        ef = functional_energy(pos[:, self.functional], nrm[:, self.functional], self.part_points, self.part_normals)
        palm_point = hand.palm_frame(T_object_palm).position[:, 0]
        ep = palm_energy(palm_point, self.heat_points, self.heat_scores, self.palm)
        return EnergyTerms(
            energy=hybrid_energy(ec, ef, ep, self.weights),
            contact=ec,
            functional=ef,
            palm=ep,
            penetration=self.collider.penetration(poses),
            self_overlap=self.collider.self_overlap(poses),
        )


class FunctionalTracker:
    """Holds the functional finger on the functional part while the annealer moves the palm.

    Each candidate's free functional-finger DOF get ``iterations`` steps of the reach stage's pad
    IK (:func:`stages.reach.solve_pad_ik`, default parameters, the palm fixed) from their current
    values toward the functional point, the pad normal toward t; the candidate's finger variables
    are replaced by the result (clamped into their ranges), so the chain moves with its finger on
    the part wherever the palm allows it.
    """

    def __init__(self, space: GraspSpace, finger: str, obj: ObjectModel, iterations: int) -> None:
        hand = space.hand
        self.space = space
        self.chain = FingerChain(hand, finger)
        # Only the free DOF are moved by the tracker; the chain's other DOF (a shared spread) follow
        # the eigengrasps.
        self.cols = [self.chain.dofs.index(d) for d in space.finger_dofs]
        self.params = dataclasses.replace(ReachParams(), iterations=iterations, roll_iterations=0)
        self.point = torch.as_tensor(obj.functional_point, dtype=hand.dtype, device=hand.device)
        self.direction = torch.as_tensor(obj.function_direction, dtype=hand.dtype, device=hand.device)
        self.first = 6 + space.n_eigen

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        T, a, _ = self.space.decode(x)
        R, p = T[:, :3, :3], T[:, :3, 3]
        target = (R.transpose(-1, -2) @ (self.point - p).unsqueeze(-1)).squeeze(-1)
        a0 = a[:, self.chain.dofs]
        res = solve_pad_ik(self.chain, target, self.direction @ R, a0, self.params, refine_roll=False, errors=False)
        v = self.space.variables
        out = x.clone()
        free = res.dofs[:, self.cols].to(x.dtype)
        out[:, self.first :] = torch.maximum(torch.minimum(free, v.upper[self.first :]), v.lower[self.first :])
        return out


def state_evaluator(
    space: GraspSpace, energy: GraspEnergy, tolerance: float, tracker: FunctionalTracker | None = None
) -> Callable[[torch.Tensor], tuple[torch.Tensor, torch.Tensor, torch.Tensor]]:
    """The annealer's evaluation of states (M, D): (legal (M,), hybrid energy (M,), the states evaluated).

    A state is legal when no collision sphere penetrates the object and no two fingers overlap
    by more than ``tolerance`` metres; with a ``tracker`` the states are first projected (the
    functional finger onto the part).
    """

    def evaluate(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if tracker is not None:
            x = tracker(x)
        T, _, q = space.decode(x)
        terms = energy(q, T)
        legal = (terms.penetration <= tolerance) & (terms.self_overlap <= tolerance)
        return legal, terms.energy, x

    return evaluate


# --- start states -------------------------------------------------------------------------------


def start_states(
    space: GraspSpace,
    params: PlanParams,
    samples: ApproachSamples,
    reach: ReachMap,
    heat_scores: np.ndarray,
    n: int,
    generator: torch.Generator,
) -> torch.Tensor:
    """Start states (n, D) of the chains (see the module docstring)."""
    hand = space.hand
    rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
    origin = hand.eigen_origin.cpu().numpy()
    dofs = np.tile(np.clip(origin, hand.a_lower.cpu().numpy(), hand.a_upper.cpu().numpy()), (n, 1))
    if params.seed_from_reach:
        eligible = np.nonzero(reach.reachable & (heat_scores > params.omega))[0]
        w = heat_scores[eligible] / heat_scores[eligible].sum()
        pick = eligible[rng.choice(len(eligible), size=n, p=w)]
        T = reach.T_object_palm[pick]
        for j, name in enumerate(reach.dof_names):
            dofs[:, hand.dof_names.index(name)] = reach.finger_dofs[pick, j]
    else:
        pick = rng.integers(len(samples.points), size=n)
        T = palm_placements(hand, samples.points[pick], samples.normals[pick], 1, generator)[:, 0].cpu().numpy()
    return space.encode(np.asarray(T, dtype=np.float64), dofs)


# --- finishing and metrics -----------------------------------------------------------------------


@dataclass(frozen=True)
class Finished:
    """Finished grasps (G of them) and their metrics, numpy."""

    T_object_palm: np.ndarray
    joints: np.ndarray
    dofs: np.ndarray
    terms: dict[str, np.ndarray]
    functional_distance: np.ndarray
    functional_angle: np.ndarray
    contact_count: np.ndarray
    epsilon: np.ndarray
    volume: np.ndarray
    epsilon_holding: np.ndarray
    volume_holding: np.ndarray

    def pad_on_part(self, params: PlanParams) -> np.ndarray:
        """(G,) bool: the functional pad touches the part (within the functional distance and angle)."""
        return (self.functional_distance <= params.functional_distance) & (
            self.functional_angle <= math.radians(params.functional_angle_deg)
        )

    def usable(self, params: PlanParams) -> np.ndarray:
        """(G,) bool: the pad on the part and penetration within ``max_penetration``: a functional grasp
        once the holding contacts give force closure."""
        return self.pad_on_part(params) & (self.terms["penetration"] <= params.max_penetration)


def pad_segment(hand: HandModel, finger: str, q: torch.Tensor, T_object_palm: torch.Tensor) -> torch.Tensor:
    """Points (B, PAD_SAMPLES, 3) along the finger's pad segment (``pad.span``), object frame."""
    f = hand.finger_index(finger)
    s = torch.linspace(float(hand.pad_span[f, 0]), float(hand.pad_span[f, 1]), PAD_SAMPLES, dtype=hand.dtype)
    local = hand.pad_point[f] + s.to(hand.device).unsqueeze(-1) * hand.pad_axis[f]
    body = hand.pad_body[f].repeat(PAD_SAMPLES)
    return hand.forward(q, T_object_palm).transform_points(body, local)


def functional_metrics(
    hand: HandModel, energy: GraspEnergy, finger: str, q: torch.Tensor, T_object_palm: torch.Tensor, t: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pad segment to the functional part's samples (B,) metres, and the pad normal's angle to t (B,) radians."""
    pad = pad_segment(hand, finger, q, T_object_palm)  # (B, P, 3)
    d = torch.cdist(pad, energy.part_points.unsqueeze(0).expand(pad.shape[0], -1, -1)).amin(dim=(-1, -2))
    n_pad = hand.pads(q, T_object_palm).normal[:, hand.finger_index(finger)]
    return d, torch.arccos(torch.clamp(n_pad @ t, -1.0, 1.0))


def refine_functional_finger(
    hand: HandModel,
    energy: GraspEnergy,
    finger: str,
    q: torch.Tensor,
    T_object_palm: torch.Tensor,
    functional_point: np.ndarray,
    direction: np.ndarray,
    params: PlanParams,
) -> torch.Tensor:
    """Joints (B, n_joints): the functional finger re-solved onto the functional part where it is not on it.

    For grasps whose pad is not within the functional tolerances, the reach stage's pad IK
    (:func:`stages.reach.solve_pad_ik`, its default parameters, the palm fixed) is run from the
    finger's current DOF toward the functional point and t; its solution replaces the finger's
    DOF when it meets the functional tolerances and the palm and finger spheres penetrate at most
    ``penetration_tolerance``. Other grasps keep ``q``.
    """
    t = torch.as_tensor(direction, dtype=hand.dtype, device=hand.device)
    dist, angle = functional_metrics(hand, energy, finger, q, T_object_palm, t)
    angle_tol = math.radians(params.functional_angle_deg)
    todo = ~((dist <= params.functional_distance) & (angle <= angle_tol))
    if not bool(todo.any()):
        return q
    chain = FingerChain(hand, finger)
    a_full = hand.dofs_from_joints(q[todo])
    T = T_object_palm[todo]
    R, p = T[:, :3, :3], T[:, :3, 3]
    f = torch.as_tensor(functional_point, dtype=hand.dtype, device=hand.device)
    target = (R.transpose(-1, -2) @ (f - p).unsqueeze(-1)).squeeze(-1)
    res = solve_pad_ik(chain, target, t @ R, a_full[:, chain.dofs], ReachParams(), refine_roll=False)
    a_new = a_full.clone()
    a_new[:, chain.dofs] = res.dofs
    q_new = hand.clamp_joints(hand.joints_from_dofs(a_new))
    d_new, ang_new = functional_metrics(hand, energy, finger, q_new, T, t)
    free = penetration_depth(chain, res.dofs, T, energy.sdf) <= params.penetration_tolerance
    ok = (d_new <= params.functional_distance) & (ang_new <= angle_tol) & free
    out = q.clone()
    rows = torch.nonzero(todo).flatten()[ok]
    out[rows] = q_new[ok]
    return out


def approach_to_contact(
    hand: HandModel, energy: GraspEnergy, q: torch.Tensor, T_object_palm: torch.Tensor, params: PlanParams
) -> torch.Tensor:
    """Palm poses (B, 4, 4) moved along the palm's approach axis until the palm touches (GraspIt's approachToContact).

    The hand moves in steps of ``APPROACH_STEP`` up to ``approach_distance``; it stops at the first
    step where a palm sphere is within ``touch`` of the surface (or penetrates), provided no sphere
    penetrates deeper than ``penetration_tolerance`` on the way. A hand whose palm makes no such
    contact keeps its pose (GraspIt: "grasp from the initial position").
    """
    if params.approach_distance <= 0:
        return T_object_palm
    B = q.shape[0]
    n = max(1, round(params.approach_distance / APPROACH_STEP))
    s = APPROACH_STEP * torch.arange(n + 1, dtype=hand.dtype, device=hand.device)  # (K,)
    axis = (T_object_palm[:, :3, :3] @ hand.palm_approach).unsqueeze(1)  # (B, 1, 3), object frame
    T = T_object_palm.unsqueeze(1).repeat(1, n + 1, 1, 1)
    T[..., :3, 3] = T[..., :3, 3] + s.view(1, -1, 1) * axis
    centers = hand.spheres(q.unsqueeze(1).expand(-1, n + 1, -1), T)  # (B, K, S, 3)
    d, _ = energy.sdf(centers)
    gap = d - hand.sphere_radius
    palm = hand.sphere_body == hand.palm_body
    palm_gap = torch.where(palm, gap, torch.inf).amin(dim=-1)  # (B, K)
    safe = torch.cumprod((gap.amin(dim=-1) >= -params.penetration_tolerance).to(torch.int64), dim=1).bool()
    touching = (palm_gap <= params.touch) & safe
    k = torch.argmax(touching.to(torch.int8), dim=1)
    k = torch.where(touching.any(dim=1), k, torch.zeros_like(k))
    return T[torch.arange(B, device=hand.device), k]


def finish(
    hand: HandModel,
    energy: GraspEnergy,
    finger: str,
    T_object_palm: torch.Tensor,
    q: torch.Tensor,
    params: PlanParams,
    functional_point: np.ndarray,
    direction: np.ndarray,
    object_center: np.ndarray,
    object_radius: float,
    friction: float,
    generator: torch.Generator,
    groups: np.ndarray | None = None,
) -> Finished:
    """Auto-grasp (fingers other than ``finger`` close until contact), every metric, and the holding retries.

    The hand first approaches to contact (:func:`approach_to_contact`), the functional finger is
    re-solved onto the part where needed (:func:`refine_functional_finger`), then the other fingers
    close (:func:`stages.autograsp.close_fingers`); with ``params.holding_retries`` grasps that are
    functional without holding force closure are retried (:func:`retry_holding`, ``generator``
    draws the perturbations; ``groups`` (B,), the attempt of each grasp, spares attempts that
    already have a functional grasp; None: every grasp is its own group), and with
    ``params.palm_first_retries`` those still without closure are re-grasped palm first
    (:func:`retry_palm_first`), and with ``params.palm_first_near`` so are the grasps near the part in
    attempts that still have no functional grasp (:func:`rescue_targets`).
    """
    T_object_palm = approach_to_contact(hand, energy, q, T_object_palm, params)
    if params.refine_functional:
        q = refine_functional_finger(hand, energy, finger, q, T_object_palm, functional_point, direction, params)
    done = close_and_measure(hand, energy, finger, T_object_palm, q, params, direction, object_center, object_radius,
                             friction)
    if params.holding_retries > 0:
        done = retry_holding(hand, energy, finger, T_object_palm, q, done, params, direction, object_center,
                             object_radius, friction, generator, groups, functional_point)
    if params.palm_first_retries > 0:
        done = retry_palm_first(hand, energy, finger, done, params, direction, functional_point, object_center,
                                object_radius, friction, generator, groups)
        if params.palm_first_near > 0:
            done = retry_palm_first(hand, energy, finger, done, params, direction, functional_point, object_center,
                                    object_radius, friction, generator, groups, rescue_targets(done, params, groups))
    return done


def close_and_measure(
    hand: HandModel,
    energy: GraspEnergy,
    finger: str,
    T_object_palm: torch.Tensor,
    q: torch.Tensor,
    params: PlanParams,
    direction: np.ndarray,
    object_center: np.ndarray,
    object_radius: float,
    friction: float,
    holding_only: bool = False,
) -> Finished:
    """Close the fingers other than ``finger`` from ``q`` (B, n_joints) at the palm poses, and measure the grasps.

    With ``holding_only`` the epsilon and volume of all contacts (functional finger included) are not
    computed (left 0), nor the holding volume (NaN): the holding retries rank their variants by the
    holding epsilon alone.
    """
    res = close_fingers(
        hand, q, T_object_palm, energy.sdf, keep_fingers=[finger], step=params.close_step, touch=params.touch,
        contact_distance=params.contact_distance, per_dof=True, self_collision=params.self_collision,
    )
    qc = res.q
    terms = energy(qc, T_object_palm)
    t = torch.as_tensor(direction, dtype=hand.dtype, device=hand.device)
    d, angle = functional_metrics(hand, energy, finger, qc, T_object_palm, t)
    contacts = sphere_contacts(hand, qc, T_object_palm, energy.sdf, params.contact_distance)
    dist, points, push, touching = contacts.distance, contacts.points, contacts.push, contacts.touching
    # Fingers crossing each other count as penetration too (re-solving the functional finger onto the part
    # can move it into a holding finger; closing stops on other fingers but cannot undo that).
    penetration = torch.maximum((hand.sphere_radius - dist).amax(dim=-1), terms.self_overlap)
    center_t = torch.as_tensor(object_center, dtype=hand.dtype, device=hand.device)
    kw = dict(friction=friction, object_center=center_t, object_radius=object_radius, edges=params.cone_edges)
    if holding_only:
        eps, vol = torch.zeros_like(dist[:, 0]), torch.zeros_like(dist[:, 0])
    else:
        eps, vol = epsilon_volume(points, push, touching, **kw)
    hold = touching & energy.holding_spheres.unsqueeze(0)
    # The retries rank variants by the holding epsilon alone: grasps provably open skip the hull.
    eps_h, vol_h = epsilon_volume(points, push, hold, **kw, volume=not holding_only)
    links = torch.zeros(touching.shape[0], hand.tree.n_bodies, dtype=hand.dtype, device=hand.device)
    links = links.index_add_(1, hand.sphere_body, touching.to(hand.dtype)) > 0
    a = hand.dofs_from_joints(qc)
    np_ = lambda x: x.detach().cpu().numpy()  # noqa: E731
    return Finished(
        T_object_palm=np_(T_object_palm),
        joints=np_(qc),
        dofs=np_(a),
        terms={
            "energy": np_(terms.energy),
            "contact": np_(terms.contact),
            "functional": np_(terms.functional),
            "palm": np_(terms.palm),
            "penetration": np_(penetration),
        },
        functional_distance=np_(d),
        functional_angle=np_(angle),
        contact_count=np_(links.sum(dim=-1)).astype(np.int32),
        epsilon=np_(eps),
        volume=np_(vol),
        epsilon_holding=np_(eps_h),
        volume_holding=np_(vol_h),
    )


def holding_dofs(hand: HandModel, finger: str) -> list[int]:
    """DOF (indices) that drive no joint of ``finger``: the holding posture the retries perturb."""
    own = hand.coupling[hand.finger_joints[finger]].abs().sum(dim=0) > 0
    return [d for d in range(hand.n_dof) if not bool(own[d])]


def retry_holding(
    hand: HandModel,
    energy: GraspEnergy,
    finger: str,
    T_object_palm: torch.Tensor,
    q_open: torch.Tensor,
    done: Finished,
    params: PlanParams,
    direction: np.ndarray,
    object_center: np.ndarray,
    object_radius: float,
    friction: float,
    generator: torch.Generator,
    groups: np.ndarray | None = None,
    functional_point: np.ndarray | None = None,
) -> Finished:
    """Re-close functional grasps whose holding contacts lack force closure from perturbed holding postures.

    For every finished grasp whose functional finger is on the part (:meth:`Finished.pad_on_part`) and whose
    penetration is within ``max_penetration`` but whose holding epsilon is 0, ``holding_retries``
    variants of its closed posture are drawn: each DOF that drives no joint of the functional finger
    (:func:`holding_dofs`: the other fingers, the thumb's rotation and opposition, a spread not
    shared with it) moves by a uniform offset in ``[-retry_spread, retry_spread]`` rad, and the
    closing DOF among them (:func:`stages.autograsp.closing_dofs`) open by ``retry_spread`` more,
    clamped to the limits; the functional finger keeps its joints in ``q_open`` (B, n_joints), the
    pre-closing joints. In the first half of the variants the palm stays; in the second half (with
    ``params.retry_shift`` > 0 and ``functional_point``) it moves by a uniform offset of up to
    ``retry_shift`` m along each palm axis and turns by up to ``10 * retry_shift`` rad about each,
    and the functional finger is re-solved onto the part where the move took it off
    (:func:`refine_functional_finger`): a one-DOF finger such as the Barrett's closes onto the same
    contact from any start, so only moving the palm changes its holding contacts. The variants
    close like the grasp (:func:`close_and_measure`), and the one with the largest positive holding
    epsilon that is still functional with penetration within ``max_penetration`` replaces the grasp
    (its palm pose, energies and metrics with it). Grasps no variant closes keep their first closing,
    so the retries can only turn a failing grasp into a functional one, never hide a failure. With
    ``groups`` (B,) (the attempt of each grasp), grasps of a group that already holds a functional
    grasp are not retried: the attempt's result is a functional grasp either way.
    """
    todo = retry_targets(done, params, groups)
    dofs = holding_dofs(hand, finger)
    if len(todo) == 0 or not dofs:
        return done
    V = params.holding_retries
    rows = torch.as_tensor(todo, device=hand.device).repeat_interleave(V)
    # From the closed posture: every holding DOF moves by a uniform offset, and the closing ones open by
    # retry_spread on top, so that closing starts clear of the object and takes few steps.
    a = hand.dofs_from_joints(torch.as_tensor(done.joints, dtype=hand.dtype, device=hand.device)[rows])
    cols = torch.as_tensor(dofs, device=hand.device)
    opening = torch.zeros(hand.n_dof, dtype=hand.dtype, device=hand.device)
    for name, closing in closing_dofs(hand).items():
        if name != finger:
            for c in closing:
                opening[c.dof] = -float(c.direction) * params.retry_spread
    noise = (2.0 * torch.rand(len(rows), len(dofs), generator=generator, dtype=hand.dtype) - 1.0) * params.retry_spread
    moved = a[:, cols] + noise.to(hand.device) + opening[cols]
    a[:, cols] = torch.maximum(torch.minimum(moved, hand.a_upper[cols]), hand.a_lower[cols])
    # Joints from the perturbed DOF; the functional finger's joints are exactly those of q_open.
    q_var = hand.clamp_joints(hand.joints_from_dofs(a))
    own = torch.as_tensor(hand.finger_joints[finger], device=hand.device)
    q_var[:, own] = q_open[rows][:, own]
    T_var = T_object_palm[rows]
    if params.retry_shift > 0 and functional_point is not None:
        # The second half of the variants also moves the palm by up to retry_shift along each palm axis and
        # turns it by up to 10 * retry_shift rad about each; the functional finger is re-solved onto the part.
        half = torch.arange(len(rows), device=hand.device) % V >= V // 2
        T_var = shift_palm(T_var, params.retry_shift, half, generator)
        q_var = refine_functional_finger(hand, energy, finger, q_var, T_var, functional_point, direction, params)
    var = close_and_measure(hand, energy, finger, T_var, q_var, params, direction, object_center,
                            object_radius, friction, holding_only=True)
    score = np.where(var.usable(params), var.epsilon_holding, 0.0)
    return keep_best_variants(hand, energy, finger, done, todo, T_var, q_var, score, params, direction,
                              object_center, object_radius, friction)


def unsolved(done: Finished, params: PlanParams, groups: np.ndarray | None) -> np.ndarray:
    """(G,) bool: the grasp's group holds no functional grasp yet (None: every grasp is its own group)."""
    solved = done.usable(params) & (done.epsilon_holding > 0)
    return ~solved if groups is None else ~np.isin(groups, np.unique(groups[solved]))


def retry_targets(done: Finished, params: PlanParams, groups: np.ndarray | None) -> np.ndarray:
    """Rows (indices) of ``done`` to retry: functional but for holding closure, in no solved group."""
    retry = done.usable(params) & (done.epsilon_holding <= 0)
    return np.nonzero(retry & unsolved(done, params, groups))[0]


def rescue_targets(done: Finished, params: PlanParams, groups: np.ndarray | None) -> np.ndarray:
    """Rows (indices) of ``done`` to re-grasp palm first although their pad is off the part: in no solved
    group, not usable (:meth:`Finished.usable`: those had their retries), the pad within
    ``params.palm_first_near`` of the part at any angle (the re-grasp re-solves the finger) and
    penetration within ``max_penetration``."""
    near = (done.functional_distance <= params.palm_first_near) & (done.terms["penetration"] <= params.max_penetration)
    return np.nonzero(near & ~done.usable(params) & unsolved(done, params, groups))[0]


def keep_best_variants(
    hand: HandModel,
    energy: GraspEnergy,
    finger: str,
    done: Finished,
    todo: np.ndarray,
    T_var: torch.Tensor,
    q_var: torch.Tensor,
    score: np.ndarray,
    params: PlanParams,
    direction: np.ndarray,
    object_center: np.ndarray,
    object_radius: float,
    friction: float,
) -> Finished:
    """``done`` with each grasp ``todo[i]`` replaced by its best-scoring variant, where that scores above 0.

    The variants are V consecutive rows per grasp of ``T_var`` (len(todo) * V, 4, 4), ``q_var`` and
    ``score`` (their holding epsilon where usable, else 0). The chosen ones are closed again with every
    metric (closing is deterministic: the same grasp).
    """
    score = score.reshape(len(todo), -1)
    V = score.shape[1]
    best = score.argmax(axis=1)
    won = np.nonzero(score[np.arange(len(todo)), best] > 0)[0]
    if len(won) == 0:
        return done
    pick = torch.as_tensor(won * V + best[won], device=hand.device)
    var = close_and_measure(hand, energy, finger, T_var[pick], q_var[pick], params, direction,
                            object_center, object_radius, friction)
    return replace_rows(done, todo[won], var)


def replace_rows(done: Finished, rows: np.ndarray, var: Finished) -> Finished:
    """``done`` with its grasps ``rows`` (R,) replaced by the R grasps of ``var``."""
    arrays = {f.name: getattr(done, f.name).copy() for f in dataclasses.fields(Finished) if f.name != "terms"}
    terms = {name: value.copy() for name, value in done.terms.items()}
    for j, g in enumerate(rows):
        for name in arrays:
            arrays[name][g] = getattr(var, name)[j]
        for name in terms:
            terms[name][g] = var.terms[name][j]
    return Finished(terms=terms, **arrays)


def shift_palm(
    T_object_palm: torch.Tensor, shift: float, mask: torch.Tensor, generator: torch.Generator
) -> torch.Tensor:
    """Palm poses (B, 4, 4) moved by uniform offsets of up to ``shift`` m along each palm axis and turned by up
    to ``10 * shift`` rad about each, where ``mask`` (B,) is set (the others keep their pose)."""
    B, dt, dev = T_object_palm.shape[0], T_object_palm.dtype, T_object_palm.device
    u = (2.0 * torch.rand(B, 6, generator=generator, dtype=dt) - 1.0).to(dev)
    u = u * torch.tensor([shift] * 3 + [10.0 * shift] * 3, dtype=dt, device=dev) * mask.unsqueeze(-1).to(dt)
    J = torch.eye(4, dtype=dt, device=dev).repeat(B, 1, 1)
    J[:, :3, :3] = torch.linalg.matrix_exp(torch.cross(
        u[:, 3:].unsqueeze(-2).expand(-1, 3, -1), torch.eye(3, dtype=dt, device=dev).expand(B, -1, -1), dim=-1
    ).transpose(-1, -2))
    J[:, :3, 3] = u[:, :3]
    return T_object_palm @ J


def palm_first(
    hand: HandModel,
    energy: GraspEnergy,
    finger: str,
    T_object_palm: torch.Tensor,
    q: torch.Tensor,
    params: PlanParams,
    functional_point: np.ndarray,
    direction: np.ndarray,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Palm poses (B, 4, 4), joints (B, n_joints) and which succeeded (B,): the grasps re-placed palm first.

    The other fingers' closing DOF open to their limits; the hand moves along the palm's approach
    axis, up to ``params.palm_first_distance``, until a palm sphere is within ``touch`` of the surface,
    no sphere of the opened fingers penetrating deeper than ``penetration_tolerance`` on the way (the
    functional finger is left out: it is placed next), by conservative advancement (each step as long
    as the palm's gap, or as keeps the other spheres within the tolerance, at most
    ``PALM_FIRST_ITERATIONS`` steps). Then the functional finger is re-solved onto the functional point facing t by the
    reach stage's pad IK, the palm's roll about its approach axis free (the palm turns about its
    own contact point, so it keeps touching). A grasp succeeds when its palm touched and the pad
    meets the functional tolerances with the palm and functional finger within
    ``penetration_tolerance``; the other fingers are left open, to be closed by the caller.
    """
    B = q.shape[0]
    a = hand.dofs_from_joints(q)
    for name, closing in closing_dofs(hand).items():
        if name != finger:
            for c in closing:
                a[:, c.dof] = hand.a_lower[c.dof] if c.direction > 0 else hand.a_upper[c.dof]
    q_open = hand.clamp_joints(hand.joints_from_dofs(a))
    own = torch.as_tensor(hand.finger_joints[finger], device=hand.device)
    q_open[:, own] = q[:, own]
    # Conservative advancement: a move by s along the axis changes no sphere's distance by more than s, so
    # each step takes the palm's gap, or what keeps the other spheres within the tolerance if less.
    axis = T_object_palm[:, :3, :3] @ hand.palm_approach  # (B, 3), object frame
    centers = hand.spheres(q_open, T_object_palm)  # (B, S, 3)
    palm = hand.sphere_body == hand.palm_body
    holding = energy.holding_spheres & ~palm
    s = torch.zeros(B, dtype=hand.dtype, device=hand.device)
    touching = torch.zeros(B, dtype=torch.bool, device=hand.device)
    moving = torch.ones(B, dtype=torch.bool, device=hand.device)
    for _ in range(PALM_FIRST_ITERATIONS):
        d, _ = energy.sdf(centers + (s.unsqueeze(-1) * axis).unsqueeze(1))
        gap = d - hand.sphere_radius  # (B, S)
        palm_gap = torch.where(palm, gap, torch.inf).amin(dim=-1)
        others = torch.where(holding, gap, torch.inf).amin(dim=-1)
        touching = (palm_gap <= params.touch) & (others >= -params.penetration_tolerance)
        step = torch.minimum(palm_gap, others + params.penetration_tolerance).clamp_min(0.0)
        step = torch.minimum(step, params.palm_first_distance - s)
        moving = ~touching & (step > 1e-6) & (palm_gap >= -params.penetration_tolerance)
        if not bool(moving.any()):
            break
        s = torch.where(moving, s + step, s)
    T_new = T_object_palm.clone()
    T_new[:, :3, 3] = T_new[:, :3, 3] + s.unsqueeze(-1) * axis
    chain = FingerChain(hand, finger)
    t = torch.as_tensor(direction, dtype=hand.dtype, device=hand.device)
    f = torch.as_tensor(functional_point, dtype=hand.dtype, device=hand.device)
    R, p = T_new[:, :3, :3], T_new[:, :3, 3]
    target = (R.transpose(-1, -2) @ (f - p).unsqueeze(-1)).squeeze(-1)
    a_open = hand.dofs_from_joints(q_open)
    res = solve_pad_ik(chain, target, t @ R, a_open[:, chain.dofs], ReachParams(), refine_roll=True)
    T_new = T_new @ roll_about_approach(chain, res.roll)
    a_open[:, chain.dofs] = res.dofs
    q_new = hand.clamp_joints(hand.joints_from_dofs(a_open))
    dist, angle = functional_metrics(hand, energy, finger, q_new, T_new, t)
    free = penetration_depth(chain, res.dofs, T_new, energy.sdf) <= params.penetration_tolerance
    ok = touching & (dist <= params.functional_distance)
    ok &= (angle <= math.radians(params.functional_angle_deg)) & free
    return T_new, q_new, ok


def retry_palm_first(
    hand: HandModel,
    energy: GraspEnergy,
    finger: str,
    done: Finished,
    params: PlanParams,
    direction: np.ndarray,
    functional_point: np.ndarray,
    object_center: np.ndarray,
    object_radius: float,
    friction: float,
    generator: torch.Generator,
    groups: np.ndarray | None = None,
    todo: np.ndarray | None = None,
) -> Finished:
    """Re-grasp palm first the functional grasps whose holding contacts still lack force closure.

    The common failure this targets (measured on the Barrett): the fingertips touch and the palm
    hangs 1-3 cm off the object, so the holding contacts are two fingertips, which cannot close.
    For each such grasp (chosen as in :func:`retry_holding`), ``palm_first_retries`` variants
    start from its palm pose, all but the first moved by :func:`shift_palm` (``palm_first_shift``);
    each is re-placed by :func:`palm_first` (the palm onto the object, the functional finger
    re-solved onto the part) and its other fingers close (:func:`close_and_measure`). The variant
    with the largest positive holding epsilon that is functional with penetration within
    ``max_penetration`` replaces the grasp; grasps no variant closes stay as they are. ``todo``
    (indices) names other grasps to re-grasp instead (:func:`rescue_targets`).
    """
    todo = retry_targets(done, params, groups) if todo is None else todo
    V = params.palm_first_retries
    if len(todo) == 0 or V == 0:
        return done
    rows = torch.as_tensor(todo, device=hand.device).repeat_interleave(V)
    T0 = torch.as_tensor(done.T_object_palm, dtype=hand.dtype, device=hand.device)[rows]
    moved = torch.arange(len(rows), device=hand.device) % V > 0
    T0 = shift_palm(T0, params.palm_first_shift, moved, generator)
    q0 = torch.as_tensor(done.joints, dtype=hand.dtype, device=hand.device)[rows]
    T_var, q_var, ok = palm_first(hand, energy, finger, T0, q0, params, functional_point, direction)
    ok_rows = torch.nonzero(ok).flatten()
    if len(ok_rows) == 0:
        return done
    var = close_and_measure(hand, energy, finger, T_var[ok_rows], q_var[ok_rows], params, direction,
                            object_center, object_radius, friction, holding_only=True)
    score = np.zeros(len(rows))
    score[ok_rows.cpu().numpy()] = np.where(var.usable(params), var.epsilon_holding, 0.0)
    return keep_best_variants(hand, energy, finger, done, todo, T_var, q_var, score, params, direction,
                              object_center, object_radius, friction)


# --- the stage ------------------------------------------------------------------------------------


def check_inputs(
    samples: ApproachSamples, reach: ReachMap, heatmap: Heatmap, obj: ObjectModel, hand: HandModel, finger: str,
    omega: float,
) -> np.ndarray:
    """The refined heatmap scores (N,) after checking that the inputs belong together and are usable.

    Raises:
        StageInputError: inputs of another object, hand or finger, or an empty refined heatmap.
    """
    if samples.object_hash != obj.content_hash():
        raise StageInputError(f"approach samples are of another object ({samples.object_name!r}): rerun sample")
    for what, art in (("reach", reach), ("cluster", heatmap)):
        if art.object_name != obj.name or art.hand_name != hand.name or art.finger != finger:
            raise StageInputError(
                f"the {what} result is for {art.object_name!r} x {art.hand_name!r} finger {art.finger!r}, not "
                f"{obj.name!r} x {hand.name!r} finger {finger!r}: rerun stages=[{what}]"
            )
    n = len(samples.points)
    if len(heatmap.point_refined) != n or len(reach.reachable) != n:
        raise StageInputError("the heatmap does not match the approach samples: rerun stages=[cluster]")
    scores = np.asarray(heatmap.point_refined, dtype=np.float64)
    usable = np.asarray(heatmap.region, dtype=bool) & np.asarray(reach.reachable, dtype=bool) & (scores > omega)
    if not usable.any():
        raise StageInputError(
            f"the refined heatmap of {obj.name!r} x {hand.name!r} has no reachable point scoring above "
            f"plan.omega = {omega}: rerun stages=[cluster] (and reach) or lower plan.omega"
        )
    return scores


def ranked(
    done: Finished, attempt: np.ndarray, A: int, params: PlanParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each attempt's ``best_k`` finished grasps in order, and which attempts' results are functional grasps.

    Within an attempt, grasps go by energy after closing (``params.rank`` "energy"), or functional grasps
    first ("verified"). Returns the kept rows of ``done`` (attempt by attempt), their rank within their
    attempt, and (A,) bool: the attempt's first grasp is a functional grasp (False for an attempt with none).
    """
    success = done.usable(params) & (done.epsilon_holding > 0)
    primary = ~success if params.rank == "verified" else np.zeros_like(success)
    order = np.lexsort((done.terms["energy"], primary, attempt))
    keep, rank = [], []
    for a in range(A):
        members = order[attempt[order] == a][: params.best_k]
        keep.extend(members.tolist())
        rank.extend(range(len(members)))
    rows = np.asarray(keep, dtype=np.int64)
    rank_arr = np.asarray(rank, dtype=np.int64)
    attempt_success = np.zeros(A, dtype=bool)
    for k in np.nonzero(rank_arr == 0)[0]:
        attempt_success[attempt[rows[k]]] = success[rows[k]]
    return rows, rank_arr, attempt_success


@dataclass(frozen=True)
class AttemptBatch:
    """Attempts planned together: their finished grasps (G rows) and annealing records (A attempts).

    Attributes:
        done: the finished grasps. attempt: (G,) int attempt of each. planned: (G,) annealer energy before
            closing. found: (G,) step counter at which each entered its chain's best list.
        trace_energy: (A, C, P) float32 chains' energies at the traced rounds; trace_round: (P,).
        legal_proposals, proposals: neighbours evaluated legal, and all. seconds_annealing: wall time.
    """

    done: Finished
    attempt: np.ndarray
    planned: np.ndarray
    found: np.ndarray
    trace_energy: np.ndarray
    trace_round: np.ndarray
    legal_proposals: int
    proposals: int
    seconds_annealing: float

    @staticmethod
    def concatenate(batches: Sequence[AttemptBatch]) -> AttemptBatch:
        """One batch of all, attempts numbered on."""
        if len(batches) == 1:
            return batches[0]
        first, offsets = batches[0], np.cumsum([0] + [len(b.trace_energy) for b in batches[:-1]])
        # Equal schedules trace the same rounds; a batch that stopped sooner is NaN after its last.
        longest = max(batches, key=lambda b: len(b.trace_round))
        P = len(longest.trace_round)
        traces = [np.pad(b.trace_energy, ((0, 0), (0, 0), (0, P - b.trace_energy.shape[2])), constant_values=np.nan)
                  for b in batches]
        cat = lambda name: np.concatenate([getattr(b.done, name) for b in batches])  # noqa: E731
        done = Finished(
            terms={k: np.concatenate([b.done.terms[k] for b in batches]) for k in first.done.terms},
            **{f.name: cat(f.name) for f in dataclasses.fields(Finished) if f.name != "terms"},
        )
        return AttemptBatch(
            done,
            np.concatenate([b.attempt + o for b, o in zip(batches, offsets, strict=True)]),
            np.concatenate([b.planned for b in batches]),
            np.concatenate([b.found for b in batches]),
            np.concatenate(traces),
            longest.trace_round,
            sum(b.legal_proposals for b in batches),
            sum(b.proposals for b in batches),
            sum(b.seconds_annealing for b in batches),
        )


@contextmanager
def single_thread() -> Iterator[None]:
    """Run torch on one CPU thread inside the block (restored after).

    The planner's tensors are small (a few hundred states per round): with several threads,
    every operation waits at an OpenMP barrier, and on a shared machine a descheduled thread
    stalls all of them (rounds became 10-100 times slower on the project's 2-core machines).
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def run(
    params: PlanParams,
    samples: ApproachSamples,
    reach: ReachMap,
    heatmap: Heatmap,
    obj: ObjectModel,
    hand: HandModel,
    finger: str,
    seed: int,
    progress: Callable[[float, str], None] | None = None,
    traced: bool = True,
) -> Grasps:
    """Plan functional grasps: ``params.attempts`` batched attempts, ``best_k`` finished grasps each.

    Args:
        params: stage parameters.
        samples: approach points, SDF grid and functional-part samples (sample stage).
        reach: palm placements and functional-finger configurations (reach stage).
        heatmap: the refined heatmap (cluster stage).
        obj: the object (function direction t, mesh bounds).
        hand: the hand (finishing and metrics in its dtype; the search runs in float32).
        finger: the functional finger.
        seed: random seed.
        progress: optional callback (fraction done, what).
        traced: the annealer's state evaluation is replayed from TorchScript traces
            (:class:`stages.tracing.TracedBatch`): the same grasps bit for bit, faster; False runs it
            as plain Python (e.g. to step through it in a debugger).

    Raises:
        StageInputError: the inputs do not belong to this object, hand and finger, or the refined
            heatmap is empty.
        ConfigError: bad energy weights.
    """
    # Inference mode skips autograd's per-operation bookkeeping (the planner takes no gradients):
    # its rounds are bound by per-operation overhead, so this alone makes an attempt about 1.2 times
    # faster, with the same grasps (benchmarks/bench_plan_overhead.py).
    with single_thread(), torch.inference_mode():
        return _run(params, samples, reach, heatmap, obj, hand, finger, seed, progress, traced)


def _run(
    params: PlanParams,
    samples: ApproachSamples,
    reach: ReachMap,
    heatmap: Heatmap,
    obj: ObjectModel,
    hand: HandModel,
    finger: str,
    seed: int,
    progress: Callable[[float, str], None] | None,
    traced: bool = True,
) -> Grasps:
    report = progress or (lambda fraction, what: None)
    weights = params.energy_weights(hand)
    scores = check_inputs(samples, reach, heatmap, obj, hand, finger, params.omega)
    t_start = time.perf_counter()
    gen = torch.Generator().manual_seed(int(seed))
    bounds = np.asarray(obj.mesh.bounds, dtype=np.float64)
    center = 0.5 * (bounds[0] + bounds[1])
    radius = float(np.linalg.norm(np.asarray(obj.mesh.vertices) - center, axis=1).max())
    palm = PalmEnergyParams(params.omega, params.max_energy, params.palm_score_gain)

    # The search runs in float32 (positions to about a micrometre), finishing in the hand's dtype.
    hand32 = HandModel(hand.meta, device=hand.device, dtype=torch.float32)
    space = GraspSpace.build(hand, center, finger, params.free_functional_finger)
    space32 = space.with_hand(hand32)
    energy32 = GraspEnergy(hand32, samples, scores, finger, weights, palm, params.self_collision)

    tracking = params.track_functional > 0 and bool(space32.finger_dofs)
    tracker = FunctionalTracker(space32, finger, obj, params.track_functional) if tracking else None
    evaluate = state_evaluator(space32, energy32, params.penetration_tolerance, tracker)
    if traced:
        # Its only branch on the batch's shape: forward kinematics turns hinges one of two ways by batch size.
        evaluate = TracedBatch(evaluate, shape_class=lambda x: x.shape[0] > MATMUL_BATCH)

    energy64 = GraspEnergy(hand, samples, scores, finger, weights, palm, params.self_collision)
    friction = obj.friction if params.friction is None else params.friction

    def distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        return state_distance(a, b, radius)

    def attempts(A: int, span: tuple[float, float]) -> AttemptBatch:
        """``A`` attempts, batched: annealing, then the best distinct states of each finished."""
        t0 = time.perf_counter()
        C = params.chains
        x0 = start_states(space, params, samples, reach, scores, A * C, gen).to(torch.float32)
        lo, width = span
        chains: ChainResult = run_chains(
            x0, space32.variables, params.schedule, evaluate, gen, distance,
            candidates=params.candidates, round_factor=params.round_factor, best_size=params.best_list,
            threshold=params.distinct_distance, progress=lambda f: report(lo + 0.9 * width * f, "annealing"),
            groups=torch.arange(A).repeat_interleave(C), resample_every=params.resample_every,
        )
        t_anneal = time.perf_counter() - t0
        report(lo + 0.9 * width, "auto-grasp")
        # The best distinct states of each attempt, then finishing in the hand's dtype.
        L, D = params.best_list, len(space.variables)
        best_states = chains.best_states.reshape(A, C * L, D).to(hand.dtype)
        best_energies = chains.best_energies.reshape(A, C * L).to(hand.dtype)
        best_steps = chains.best_steps.reshape(A, C * L)
        rows, attempt_of, planned, found = [], [], [], []
        for a in range(A):
            k = max(params.best_k, params.finish_k)
            idx = select_distinct(best_states[a], best_energies[a], k, distance, params.distinct_distance)
            rows.append(best_states[a][idx])
            attempt_of += [a] * len(idx)
            planned.append(best_energies[a][idx])
            found.append(best_steps[a][idx])
        states = torch.cat(rows)
        if states.shape[0] == 0:
            raise StageInputError(
                f"no chain of {obj.name!r} x {hand.name!r} ever reached a collision-free state: "
                "raise plan.steps or plan.penetration_tolerance"
            )
        T, _, q = space.decode(states)
        attempt = np.asarray(attempt_of, dtype=np.int64)
        done = finish(
            hand, energy64, finger, T, q, params, obj.functional_point, obj.function_direction, center, radius,
            friction, generator=gen, groups=attempt,
        )
        return AttemptBatch(
            done, attempt, torch.cat(planned).cpu().numpy(), torch.cat(found).cpu().numpy(),
            chains.trace_energy.reshape(A, C, -1).cpu().numpy().astype(np.float32), chains.trace_round.cpu().numpy(),
            chains.legal_proposals, chains.proposals, t_anneal,
        )

    # The extra attempts run only when no attempt of the first batch found a functional grasp.
    A0, A1 = params.attempts, params.extra_attempts
    share = A0 / (A0 + A1)
    batches = [attempts(A0, (0.0, share if A1 else 1.0))]
    if A1 and not ranked(batches[0].done, batches[0].attempt, A0, params)[2].any():
        batches.append(attempts(A1, (share, 1.0 - share)))
    batch = AttemptBatch.concatenate(batches)
    done, attempt, A = batch.done, batch.attempt, len(batch.trace_energy)
    seconds = time.perf_counter() - t_start

    functional_ok = done.pad_on_part(params)
    force_closure = done.epsilon_holding > 0
    success = done.usable(params) & force_closure
    order, rank_arr, attempt_success = ranked(done, attempt, A, params)
    pick = lambda arr: np.asarray(arr)[order]  # noqa: E731
    eigen = hand.eigen_from_dofs(torch.as_tensor(done.dofs, dtype=hand.dtype, device=hand.device))
    report(1.0, "done")
    return Grasps(
        T_object_palm=pick(done.T_object_palm),
        joints=pick(done.joints),
        dofs=pick(done.dofs),
        eigen=pick(eigen.cpu().numpy()),
        energy=pick(done.terms["energy"]),
        energy_contact=pick(done.terms["contact"]),
        energy_functional=pick(done.terms["functional"]),
        energy_palm=pick(done.terms["palm"]),
        energy_planned=pick(batch.planned),
        step_found=pick(batch.found),
        functional_distance=pick(done.functional_distance),
        functional_angle=pick(done.functional_angle),
        penetration=pick(done.terms["penetration"]),
        contact_count=pick(done.contact_count),
        epsilon=pick(done.epsilon),
        volume=pick(done.volume),
        epsilon_holding=pick(done.epsilon_holding),
        volume_holding=pick(done.volume_holding),
        functional_ok=pick(functional_ok),
        force_closure=pick(force_closure),
        success=pick(success),
        attempt=pick(attempt),
        rank=rank_arr,
        attempt_success=attempt_success,
        trace_energy=batch.trace_energy,
        trace_round=batch.trace_round,
        joint_names=list(hand.joint_names),
        dof_names=list(hand.dof_names),
        eigen_names=list(hand.eigen_names),
        variable_names=list(space.variables.names),
        finger=finger,
        object_name=obj.name,
        object_hash=obj.content_hash(),
        hand_name=hand.name,
        weights=dict(weights.__dict__),
        attempts=A,
        extra_attempts=len(batch.trace_energy) - params.attempts,
        chains=params.chains,
        steps=params.steps,
        legal_steps=params.schedule.legal_steps,
        seeded=params.seed_from_reach,
        free_functional_finger=params.free_functional_finger,
        legal_fraction=batch.legal_proposals / max(1, batch.proposals),
        seconds_annealing=batch.seconds_annealing,
        seconds_per_attempt=seconds / A,
    )
