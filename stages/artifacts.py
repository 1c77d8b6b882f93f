"""Typed stage results (artifacts): small frozen dataclasses of arrays and attributes.

One generic function pair in :mod:`pipeline.store` saves and loads any of them:
``np.ndarray`` fields become zarr arrays, every other field a JSON attribute.
Each class names the stage that writes it and a schema version that enters the
stage's cache key, so a format change never reads stale results.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np


@dataclass(frozen=True)
class ApproachSamples:
    """Output of the sample stage: approach points and the object's query geometry.

    Attributes:
        points: approach points (N, 3), metres, object frame, on the surface.
        normals: outward unit normals (N, 3) at the points.
        faces: mesh face (N,) each point lies on.
        surface_points, surface_normals, surface_faces: dense area-uniform surface
            samples (M, 3), (M, 3), (M,) for batched nearest-point queries.
        surface_functional: (M,) bool, sample lies on the functional part.
        sdf_values: signed distance grid (nx, ny, nz), metres, negative inside.
        sdf_origin: (3,) position of grid node (0, 0, 0), metres.
        sdf_spacing: grid cell size, metres.
        object_name: the object spec's name. object_hash: its content hash.
    """

    STAGE: ClassVar[str] = "sample"
    SCHEMA_VERSION: ClassVar[int] = 1

    points: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    surface_points: np.ndarray
    surface_normals: np.ndarray
    surface_faces: np.ndarray
    surface_functional: np.ndarray
    sdf_values: np.ndarray
    sdf_origin: np.ndarray
    sdf_spacing: float
    object_name: str
    object_hash: str

    def summary(self) -> str:
        """One line for the run summary."""
        return (
            f"{len(self.points)} approach points, {len(self.surface_points)} surface samples "
            f"({int(self.surface_functional.sum())} on the functional part), "
            f"SDF grid {'x'.join(map(str, self.sdf_values.shape))} at {self.sdf_spacing * 1000:.1f} mm"
        )


#: Outcome codes of a reach trial, from worst to best; a point's code is its best trial's.
REACH_OUTCOMES: tuple[str, ...] = ("no_ik", "joint_limits", "orientation", "off_part", "penetration", "reachable")


@dataclass(frozen=True)
class ReachMap:
    """Output of the reach stage: functional reachability and score per approach point.

    N approach points (the sample stage's order), F functional-finger DOF, C chain joints,
    V mesh vertices.

    Attributes:
        reachable: (N,) bool, some trial put the pad on the functional point within
            tolerance, facing t, within joint limits, without penetration.
        outcome: (N,) int8, index into REACH_OUTCOMES of the point's best trial.
        outcome_counts: (N, len(REACH_OUTCOMES)) int32, trials per outcome.
        score: (N,) weighted directional manipulability of the best reachable trial,
            m^2/rad^2 (J in m/rad; 0 where unreachable).
        score_normalised: (N,) score / p99, clipped to [0, 1].
        vertex_score: (V,) normalised score interpolated onto the mesh vertices.
        T_object_palm: (N, 4, 4) palm body pose of the best trial (object frame).
        finger_dofs: (N, F) actuated DOF values of the functional finger, radians.
        finger_joints: (N, C) joint values of its chain, radians.
        position_error: (N,) metres, pad to functional point, best trial.
        angle_error: (N,) radians, pad normal to t, best trial.
        penetration: (N,) metres, deepest collision-sphere penetration of palm and finger, best trial
            (NaN where the pad never met the part, so no collision check ran).
        pad_offset: (N,) metres along the pad's axis where it touches, best trial.
        meeting_point: (N, 3) metres, object frame: where the pad meets the functional part, best trial.
        finger: functional finger name; dof_names: its DOF (F); joint_names: its chain joints (C).
        trials: trials per point. p99: the normalising score. reachable_fraction: of the N points.
        object_name, hand_name: what it was computed for.
    """

    STAGE: ClassVar[str] = "reach"
    SCHEMA_VERSION: ClassVar[int] = 2

    reachable: np.ndarray
    outcome: np.ndarray
    outcome_counts: np.ndarray
    score: np.ndarray
    score_normalised: np.ndarray
    vertex_score: np.ndarray
    T_object_palm: np.ndarray
    finger_dofs: np.ndarray
    finger_joints: np.ndarray
    position_error: np.ndarray
    angle_error: np.ndarray
    penetration: np.ndarray
    pad_offset: np.ndarray
    meeting_point: np.ndarray
    finger: str
    dof_names: list[str]
    joint_names: list[str]
    trials: int
    p99: float
    reachable_fraction: float
    object_name: str
    hand_name: str

    def metrics(self) -> dict[str, float]:
        """Key figures for sweep tables."""
        s = self.score_normalised[self.reachable]
        return {
            "reachable_fraction": self.reachable_fraction,
            "reachable_points": int(self.reachable.sum()),
            "score_median": float(np.median(s)) if s.size else 0.0,
        }

    def summary(self) -> str:
        """Reachable fraction, score distribution and why the rest failed."""
        counts = np.bincount(self.outcome.astype(np.int64), minlength=len(REACH_OUTCOMES))
        failed = ", ".join(f"{REACH_OUTCOMES[i]} {counts[i]}" for i in range(len(REACH_OUTCOMES) - 1) if counts[i])
        s = self.score_normalised[self.reachable]
        dist = "no scores"
        if s.size:
            q1, q2, q3 = np.quantile(s, [0.25, 0.5, 0.75])
            dist = f"normalised score median {q2:.2f}, quartiles {q1:.2f}-{q3:.2f}"
        return (
            f"finger {self.finger}: {self.reachable.sum()}/{len(self.reachable)} points reachable "
            f"({100 * self.reachable_fraction:.1f} %), {self.trials} trials each; {dist}; "
            f"p99 {self.p99:.3g} m^2/rad^2; unreachable: {failed or 'none'}"
        )


@dataclass(frozen=True)
class Heatmap:
    """Output of the cluster stage: the approach heatmap and its refined region.

    Attributes:
        point_score: (N,) the full normalised heatmap per approach point (from reach).
        point_refined: (N,) the refined heatmap: point_score inside the selected cluster, 0 elsewhere.
        labels: (N,) int32 HDBSCAN cluster label per point (-1: noise or unreachable).
        region: (N,) bool, the point lies in the selected cluster.
        vertex_score: (V,) full heatmap on the mesh vertices.
        vertex_refined: (V,) refined heatmap on the mesh vertices.
        selected: label of the selected cluster.
        cluster_sizes, cluster_mean_scores: per label 0..K-1.
        clustered: False when there were too few reachable points for HDBSCAN (or all were
            noise) and every reachable point was taken as cluster 0.
        object_name, hand_name, finger: what it was computed for.
    """

    STAGE: ClassVar[str] = "cluster"
    SCHEMA_VERSION: ClassVar[int] = 1

    point_score: np.ndarray
    point_refined: np.ndarray
    labels: np.ndarray
    region: np.ndarray
    vertex_score: np.ndarray
    vertex_refined: np.ndarray
    selected: int
    cluster_sizes: list[int]
    cluster_mean_scores: list[float]
    clustered: bool
    object_name: str
    hand_name: str
    finger: str

    def metrics(self) -> dict[str, float]:
        """Key figures for sweep tables."""
        return {"clusters": len(self.cluster_sizes), "region_points": int(self.region.sum())}

    def summary(self) -> str:
        """Cluster count and the selected cluster's size."""
        k = len(self.cluster_sizes)
        how = "" if self.clustered else " (too few reachable points for HDBSCAN: all taken as one cluster)"
        return (
            f"{k} cluster{'' if k == 1 else 's'}{how} over {int((self.labels >= 0).sum())} clustered points; "
            f"selected cluster {self.selected}: {int(self.region.sum())} points, mean score "
            f"{self.cluster_mean_scores[self.selected]:.2f}"
        )


@dataclass(frozen=True)
class SimResults:
    """Output of the simulate stage: each grasp's MuJoCo checks (stages/sim_protocol.py), G grasps.

    Deviations are of the object's in-hand pose (centre of mass and orientation in the palm frame).
    NaN marks a figure whose step did not run (rejected grasps run nothing; a failed lift ends the rollout).

    Attributes:
        passed: (G,) bool, lift, press and disturbance all passed.
        rejected: (G,) bool, deep initial penetration: not simulated.
        initial_penetration: (G,) m, deepest hand-object penetration at the planned configuration.
        lift_ok: (G,) bool; lift_deviation: (G,) m; lift_angle: (G,) rad (largest during the lift).
        press_ok: (G,) bool; press_force: (G,) N, largest push along t on the functional part;
            press_deviation: (G,) m, the object's in-hand motion during the press.
        disturb_ok: (G,) bool, held in all six directions; disturb_deviation: (G, 6) m and
            disturb_angle: (G, 6) rad, largest per direction (order ``directions``).
        weakest_direction: (G,) int8 index into ``directions`` of the collapse ramp (-1: not run).
        collapse_force: (G,) N at which the object left the hand (``collapse_max_force`` when held).
        collapse_held: (G,) bool, the object stayed in hand up to ``collapse_max_force``.
        directions: the disturbance directions ("+x", ...), world frame = object frame at the start.
        finger, object_name, object_hash, hand_name: what was simulated.
        object_mass: kg. required_press_force, disturb_force, collapse_max_force: N, the protocol's.
    """

    STAGE: ClassVar[str] = "simulate"
    SCHEMA_VERSION: ClassVar[int] = 1

    passed: np.ndarray
    rejected: np.ndarray
    initial_penetration: np.ndarray
    lift_ok: np.ndarray
    lift_deviation: np.ndarray
    lift_angle: np.ndarray
    press_ok: np.ndarray
    press_force: np.ndarray
    press_deviation: np.ndarray
    disturb_ok: np.ndarray
    disturb_deviation: np.ndarray
    disturb_angle: np.ndarray
    weakest_direction: np.ndarray
    collapse_force: np.ndarray
    collapse_held: np.ndarray
    directions: list[str]
    finger: str
    object_name: str
    object_hash: str
    hand_name: str
    object_mass: float
    required_press_force: float
    disturb_force: float
    collapse_max_force: float

    def summary(self) -> str:
        """Passes per step and the Table II figures."""
        g = len(self.passed)
        row = self.table_ii_row()
        dev = "-" if not np.isfinite(row["deviation_mean_cm"]) else (
            f"{row['deviation_mean_cm']:.2f} +- {row['deviation_std_cm']:.2f} cm"
        )
        force = "-" if not np.isfinite(row["collapse_mean_n"]) else (
            f"{row['collapse_mean_n']:.1f} +- {row['collapse_std_n']:.1f} N ({row['collapse_held']} held to "
            f"{self.collapse_max_force:g} N)"
        )
        return (
            f"{int(self.passed.sum())}/{g} grasps pass (finger {self.finger}): {int(self.rejected.sum())} rejected "
            f"for penetration, lift {int(self.lift_ok.sum())}, press {int(self.press_ok.sum())}, "
            f"{self.disturb_force:g} N disturbance {int(self.disturb_ok.sum())}; deviation {dev}; collapse {force}"
        )

    def metrics(self) -> dict[str, float]:
        """Key figures for run and sweep tables: grasps passing, simulated, and the Table II means."""
        row = self.table_ii_row()
        return {
            "passed": int(np.asarray(self.passed, dtype=bool).sum()),
            "simulated": int((~np.asarray(self.rejected, dtype=bool)).sum()),
            "deviation_mean_cm": float(row["deviation_mean_cm"]),
            "collapse_mean_n": float(row["collapse_mean_n"]),
        }

    def table_ii_row(self) -> dict[str, str | int | float]:
        """The paper's Table II figures: success / trials, object deviation (cm) under the disturbance and
        collapse force (N), mean and std over the passing grasps (deviation over their six directions;
        a grasp that held to ``collapse_max_force`` counts with that force, ``collapse_held`` says how many).
        """
        ok = np.asarray(self.passed, dtype=bool)
        dev = 100.0 * np.asarray(self.disturb_deviation, dtype=np.float64)[ok].ravel()
        force = np.asarray(self.collapse_force, dtype=np.float64)[ok]
        stat = lambda x: (float(np.mean(x)), float(np.std(x))) if x.size else (float("nan"), float("nan"))  # noqa: E731
        (dm, ds), (fm, fs) = stat(dev), stat(force)
        return {
            "object": self.object_name,
            "hand": self.hand_name,
            "successes": int(ok.sum()),
            "trials": len(ok),
            "deviation_mean_cm": dm,
            "deviation_std_cm": ds,
            "collapse_mean_n": fm,
            "collapse_std_n": fs,
            "collapse_held": int(np.asarray(self.collapse_held, dtype=bool)[ok].sum()),
        }


def format_epsilon(value: float) -> str:
    """A Ferrari-Canny epsilon for display: 3 decimals, or 2 significant digits when positive but below 0.001
    (a weak closure must not read as 0.000, which is no closure)."""
    v = float(value)
    return f"{v:.1e}" if 0.0 < v < 1e-3 else f"{v:.3f}"


@dataclass(frozen=True)
class Grasps:
    """Output of the plan stage: functional grasps, ``best_k`` per attempt, finished by auto-grasp.

    G grasps (rows grouped by attempt, each attempt's ordered by energy after closing: its row
    with ``rank`` 0 is the attempt's result), A attempts, C chains per attempt, P trace points.
    Energies are GraspIt's mm equivalents (:mod:`stages.grasp_energy`).

    Attributes:
        T_object_palm: (G, 4, 4) palm body pose, object frame, metres.
        joints: (G, n_joints) joint values after closing, radians, in ``joint_names`` order.
        dofs: (G, n_dof) actuated DOF values (``dof_names``). eigen: (G, n_eigen) eigengrasp
            amplitudes whose image is the projection of ``dofs`` on the eigengrasps (``eigen_names``).
        energy, energy_contact, energy_functional, energy_palm: (G,) hybrid energy and its terms
            after closing. energy_planned: (G,) the annealer's energy of the state before closing.
        step_found: (G,) GraspIt step counter k at which the state entered its chain's best list.
        functional_distance: (G,) metres, functional pad segment to the functional part's samples.
        functional_angle: (G,) radians, pad normal to the function direction t.
        penetration: (G,) metres, deepest collision-sphere penetration into the object or of two fingers'
            spheres into each other (<= 0: none).
        contact_count: (G,) links (palm included) touching: with a collision sphere within the contact
            distance of the surface (:mod:`pipeline.contact_report` lists their contact points).
        epsilon, volume: (G,) Ferrari-Canny epsilon and wrench-hull volume of all contacts.
        epsilon_holding, volume_holding: (G,) the same without the functional finger's contacts.
        functional_ok: (G,) bool, pad on the functional part within tolerance, facing t.
        force_closure: (G,) bool, epsilon_holding > 0.
        success: (G,) bool, a functional grasp: functional_ok, penetration within the limit, force closure.
        attempt: (G,) int attempt index. rank: (G,) int position within the attempt.
        attempt_success: (A,) bool, the attempt's first grasp is a functional grasp.
        trace_energy: (A, C, P) float32 each chain's current energy at the traced rounds (NaN before
            its first legal state). trace_round: (P,) the traced rounds.
        joint_names, dof_names, eigen_names, variable_names: column names (variable_names: the
            annealer's search variables).
        finger, object_name, object_hash, hand_name: what was planned.
        weights: the energy weights {alpha, beta, gamma} used.
        attempts, chains, steps (GraspIt step count), legal_steps (per chain): the run's size.
            extra_attempts: how many of the attempts ran after the first ones found no functional grasp
            (the last ones; 0: none ran).
        seeded: chains started at the reach stage's placements. free_functional_finger: the
            functional finger's DOF were search variables.
        legal_fraction: share of evaluated neighbours that were collision-free.
        seconds_annealing: wall time of the annealing of all attempts; seconds_per_attempt: the
            whole stage's wall time divided by the attempts.
    """

    STAGE: ClassVar[str] = "plan"
    # 2: closing stops on other fingers, and fingers crossing each other count as penetration.
    # 3: finger-against-finger overlap as direct distances (not |a|^2 + |b|^2 - 2 a.b), which rounds differently.
    # 4: extra_attempts (after a failed first batch); hinge rotations of small batches by batched products.
    SCHEMA_VERSION: ClassVar[int] = 4

    T_object_palm: np.ndarray
    joints: np.ndarray
    dofs: np.ndarray
    eigen: np.ndarray
    energy: np.ndarray
    energy_contact: np.ndarray
    energy_functional: np.ndarray
    energy_palm: np.ndarray
    energy_planned: np.ndarray
    step_found: np.ndarray
    functional_distance: np.ndarray
    functional_angle: np.ndarray
    penetration: np.ndarray
    contact_count: np.ndarray
    epsilon: np.ndarray
    volume: np.ndarray
    epsilon_holding: np.ndarray
    volume_holding: np.ndarray
    functional_ok: np.ndarray
    force_closure: np.ndarray
    success: np.ndarray
    attempt: np.ndarray
    rank: np.ndarray
    attempt_success: np.ndarray
    trace_energy: np.ndarray
    trace_round: np.ndarray
    joint_names: list[str]
    dof_names: list[str]
    eigen_names: list[str]
    variable_names: list[str]
    finger: str
    object_name: str
    object_hash: str
    hand_name: str
    weights: dict[str, float]
    attempts: int
    extra_attempts: int
    chains: int
    steps: int
    legal_steps: int
    seeded: bool
    free_functional_finger: bool
    legal_fraction: float
    seconds_annealing: float
    seconds_per_attempt: float

    def metrics(self) -> dict[str, float]:
        """Key figures for run and sweep tables: attempts with a functional grasp, time, the best grasp's energy."""
        i = self.best_index()
        return {
            "functional_attempts": int(np.asarray(self.attempt_success, dtype=bool).sum()),
            "attempts": int(self.attempts),
            "extra_attempts": int(self.extra_attempts),
            "seconds_per_attempt": float(self.seconds_per_attempt),
            "best_energy": float(self.energy[i]),
        }

    def failure_reasons(self, i: int) -> list[str]:
        """Why grasp ``i`` is not a functional grasp (empty when it is one)."""
        if bool(self.success[i]):
            return []
        why = []
        if not self.functional_ok[i]:
            why.append("functional pad off the part or not facing t")
        if not self.force_closure[i]:
            why.append("holding contacts without force closure")
        if self.functional_ok[i] and self.force_closure[i]:
            why.append("penetration over the limit")
        return why

    def best_index(self) -> int:
        """Row of the grasp to show: the lowest-energy functional grasp, else the lowest-energy grasp."""
        ok = np.nonzero(self.success)[0]
        rows = ok if ok.size else np.arange(len(self.energy))
        return int(rows[np.argmin(self.energy[rows])])

    def summary(self) -> str:
        """Attempts that found a functional grasp, and the shown grasp's energies and metrics."""
        n_ok = int(np.asarray(self.attempt_success).sum())
        first = self.attempts - self.extra_attempts
        extra = f" ({first} without a functional grasp, then {self.extra_attempts} more)" if self.extra_attempts else ""
        head = (
            f"{self.attempts} attempt(s){extra} x {self.chains} chains, {self.steps} steps ({self.legal_steps} legal), "
            f"{'seeded from reach' if self.seeded else 'unseeded'}, finger {self.finger}: "
        )
        i = self.best_index()
        metrics = (
            f"E {self.energy[i]:.2f} (contact {self.energy_contact[i]:.2f}, "
            f"functional {self.energy_functional[i]:.2f}, palm {self.energy_palm[i]:.2f}), "
            f"pad {1000 * self.functional_distance[i]:.1f} mm / "
            f"{np.degrees(self.functional_angle[i]):.0f} deg from the part, penetration "
            f"{1000 * max(0.0, float(self.penetration[i])):.1f} mm, {int(self.contact_count[i])} links touching, "
            f"epsilon {format_epsilon(self.epsilon[i])} (holding {format_epsilon(self.epsilon_holding[i])})"
        )
        timing = f"; {self.seconds_per_attempt:.2f} s per attempt"
        if n_ok:
            return f"{head}functional grasp in {n_ok}/{self.attempts} attempts; best: {metrics}{timing}"
        why = self.failure_reasons(i)
        return (
            f"{head}NO functional grasp found in {self.attempts} attempt(s) ({'; '.join(why)}); "
            f"closest: {metrics}{timing}"
        )


#: Outcomes of an execution: every phase reached its goal and the twin saw the lift and the press (or no twin
#: judged them); every phase reached its goal but the lift or the press failed; a phase failed and the robot was
#: stopped.
EXECUTION_OUTCOMES: tuple[str, ...] = ("succeeded", "failed", "aborted")


@dataclass(frozen=True)
class ExecutionResult:
    """Output of the execute stage: what was sent, what the robot did, and the outcome.

    P phases (planned), S joint-state samples, C commands. Times are seconds from the start of the execution
    (this process's monotonic clock).

    Attributes:
        outcome: one of :data:`EXECUTION_OUTCOMES`. reason: one line (empty when succeeded).
        phases: phase names (P). phase_status: per phase "ok", "rejected", "timeout", "link_lost", "hold",
            "error" or "skipped". phase_reason: one line each. phase_start, phase_seconds: (P,) s.
        lifted, pressed: the twin's verdicts (None: no twin diagnostics to judge by).
        lift_height: m the tool rose (twin; NaN otherwise). press_force: N, largest push along t during actuate.
        state_time: (S,) s. state_q, state_qd: (S, n) rad, rad/s. state_phase: (S,) int phase index (-1 before).
        wrist_time: (W,) s; wrist_pose: (W, 4, 4) palm poses, robot world frame.
        command_time: (C,) s. command_seq: (C,) int. command_phase: (C,) int. command_accepted: (C,) bool.
        command_topics, command_reasons: (C) strings.
        grasp_index: the row executed. joint_names: (n). robot: the server's description (driver, hand, object).
        hand_name, object_name, object_hash, finger: what was executed.
        object_time: (O,) s; object_pose: (O, 4, 4) the tool's pose (``object_pose`` topic), robot world frame.
        twin_time: (K,) s of the status samples with twin figures; twin_lift: (K,) m the tool's lift;
            twin_press: (K,) N, the largest push on the functional part along t since the previous status sample;
            twin_dropped: (K,) s of simulated time the twin has dropped so far, having fallen more than its
            ``max_lag`` behind the wall clock (a loaded machine: the motion it simulates is then not the one
            commanded, and its verdicts are less trustworthy).
    """

    STAGE: ClassVar[str] = "execute"
    SCHEMA_VERSION: ClassVar[int] = 2

    outcome: str
    reason: str
    phases: list[str]
    phase_status: list[str]
    phase_reason: list[str]
    phase_start: np.ndarray
    phase_seconds: np.ndarray
    lifted: bool | None
    pressed: bool | None
    lift_height: float
    press_force: float
    state_time: np.ndarray
    state_q: np.ndarray
    state_qd: np.ndarray
    state_phase: np.ndarray
    wrist_time: np.ndarray
    wrist_pose: np.ndarray
    command_time: np.ndarray
    command_seq: np.ndarray
    command_phase: np.ndarray
    command_accepted: np.ndarray
    command_topics: list[str]
    command_reasons: list[str]
    grasp_index: int
    joint_names: list[str]
    robot: dict[str, Any]
    hand_name: str
    object_name: str
    object_hash: str
    finger: str
    object_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    object_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))
    twin_time: np.ndarray = field(default_factory=lambda: np.zeros(0))
    twin_lift: np.ndarray = field(default_factory=lambda: np.zeros(0))
    twin_press: np.ndarray = field(default_factory=lambda: np.zeros(0))
    twin_dropped: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def summary(self) -> str:
        """One line: outcome, the phases' results, lift and press, and the twin's dropped time if any."""
        done = [f"{n} {s}" for n, s in zip(self.phases, self.phase_status, strict=True) if s != "skipped"]
        verdict = ""
        if self.lifted is not None:
            verdict = (
                f"; lifted {'yes' if self.lifted else 'no'} ({100 * self.lift_height:.1f} cm), pressed "
                f"{'yes' if self.pressed else 'no'} ({self.press_force:.2f} N)"
            )
        dropped = self.dropped_during_phases()
        if dropped > 0:
            verdict += f"; the twin fell behind the wall clock and dropped {dropped:.2f} s of simulated time"
        why = f" ({self.reason})" if self.reason else ""
        return f"{self.outcome}{why}: grasp {self.grasp_index}, " + ", ".join(done) + verdict

    def dropped_during_phases(self) -> float:
        """Seconds of simulated time the twin dropped from the first phase's start on (0 without a twin): what
        it drops while starting up, before any command, changes no motion."""
        if len(self.twin_dropped) == 0 or not np.isfinite(self.phase_start[0]):
            return 0.0
        before = self.twin_dropped[self.twin_time <= self.phase_start[0]]
        return float(self.twin_dropped[-1] - (before[-1] if len(before) else 0.0))

    def log_lines(self) -> list[str]:
        """The command and state log as JSON lines (commands, then joint states; times s from the start)."""
        out = []
        for i in range(len(self.command_seq)):
            out.append(json.dumps({
                "t": round(float(self.command_time[i]), 6), "kind": "command", "topic": self.command_topics[i],
                "seq": int(self.command_seq[i]), "phase": self.phases[int(self.command_phase[i])],
                "accepted": bool(self.command_accepted[i]), "reason": self.command_reasons[i],
            }))
        for i in range(len(self.state_time)):
            k = int(self.state_phase[i])
            out.append(json.dumps({
                "t": round(float(self.state_time[i]), 6), "kind": "joint_states",
                "phase": self.phases[k] if k >= 0 else "", "q": np.round(self.state_q[i], 6).tolist(),
                "qd": np.round(self.state_qd[i], 6).tolist(),
            }))
        return out

