"""The MuJoCo twin: a driver that simulates the hand on its wrist and the tool, in real time.

It reuses the simulate stage's scene and primitives (:mod:`stages.sim_scene`,
:class:`stages.sim_protocol.Rollout`): the hand's own MJCF with its position
actuators, the palm driven through a stiff weld by a mocap body (an infinitely
strong arm), and the tool as a free body whose collision shape is its convex
decomposition. What the twin adds is a robot's behaviour:

- **World frame** = the tool's frame at the start: the tool stands at the origin,
  held by a fixture (the scene's ``object_hold`` weld) as if clamped on a table,
  under gravity. The fixture lets go when the hand lifts the tool off it: at the
  first upward palm motion while at least ``release_contacts`` hand bodies touch the tool.
  A table just under the tool (``TABLE_GAP``) catches it when a grasp drops it; only the
  tool collides with it (the hand has no arm to keep above it). The tool's pose is
  published like a perception node's (``object_pose``).
- **Setpoints** are followed as a robot's servos follow them: joint setpoints
  become the MJCF actuators' targets (``actuator_length @ q``: transmissions are
  linear), the palm setpoint moves the mocap body.
- **Free-space moves** (``free``) stand in for an arm's collision-free transit: the
  twin has no arm and no motion planner, so contacts are off while one runs.
- **Real time**: :meth:`advance` steps the physics up to the wall clock (at most
  ``max_lag`` behind; a slower machine drops time and counts it).
- **Diagnostics** for tests and logs: the tool's lift (its centre of mass height
  above the start, m), the hand bodies touching it, and the force the functional
  finger's links push the functional part along the function direction t with
  (:meth:`stages.sim_protocol.Rollout.press_force`, N, measured every ``CHECK_INTERVAL`` of
  simulated time): the latest, the largest since the previous :meth:`diagnostics` (so a status
  stream at any rate misses no peak) and the largest so far.

Joint order is HandModel's. Lengths metres, angles radians, forces newtons.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from hardware.driver import DriverState
from stages.errors import ConfigError
from stages.hand_model import HandModel
from stages.object_model import ObjectModel
from stages.params import get_float, get_int, reject_unknown
from stages.sim_protocol import CHECK_INTERVAL, Rollout
from stages.sim_scene import DecompositionSettings, SceneSpec, convex_decomposition
from stages.simulate import check_actuation, functional_region

#: m between the tool's lowest point and the table under it at the start.
TABLE_GAP = 0.0005


@dataclass(frozen=True)
class TwinSettings:
    """The ``twin`` config group of the robot server.

    Attributes:
        timestep: MuJoCo timestep, s.
        home_position: (3,) the palm's start position relative to the top centre of the tool's bounding box,
            metres, world frame (clear of the tool: the hand starts in free space).
        home_rpy: (3,) the palm's start orientation, roll-pitch-yaw (extrinsic x, y, z), radians.
        release_contacts: hand bodies that must touch the tool for the fixture to let go.
        region_tolerance: m, a contact counts on the functional part within this distance of it.
        max_lag: s the simulation may fall behind the wall clock before it drops time.
        cache_dir: where convex decompositions are cached (None: computed at every start).
        decomposition_threshold, max_hulls, max_hull_vertices, seed: CoACD settings (as the simulate stage's).
    """

    timestep: float = 0.002
    home_position: tuple[float, float, float] = (0.0, 0.0, 0.15)
    home_rpy: tuple[float, float, float] = (np.pi, 0.0, 0.0)
    release_contacts: int = 2
    region_tolerance: float = 0.005
    max_lag: float = 0.05
    cache_dir: Path | None = None
    decomposition_threshold: float = 0.03
    max_hulls: int = 16
    max_hull_vertices: int = 64
    seed: int = 0

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any]) -> TwinSettings:
        """Validated settings from the ``twin`` mapping.

        Raises:
            ConfigError: a value missing or out of range.
        """
        p = "twin"
        floats = {
            "timestep": (1e-4, 0.01),
            "region_tolerance": (0.0, 0.05),
            "max_lag": (0.001, 10.0),
            "decomposition_threshold": (0.01, 1.0),
        }
        ints = {"release_contacts": 1, "max_hulls": -1, "max_hull_vertices": 4, "seed": 0}
        reject_unknown(cfg, set(floats) | set(ints) | {"home_position", "home_rpy", "cache_dir"}, p)
        values: dict[str, Any] = {k: get_float(cfg, k, p, lo, hi) for k, (lo, hi) in floats.items()}
        values.update({k: get_int(cfg, k, p, minimum=lo) for k, lo in ints.items()})
        for key in ("home_position", "home_rpy"):
            v = cfg.get(key)
            try:
                arr = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError):
                arr = np.zeros(0)
            if arr.shape != (3,) or not np.all(np.isfinite(arr)):
                raise ConfigError(f"{p}.{key} = {v!r}: expected 3 finite numbers")
            values[key] = tuple(float(x) for x in arr)
        cache = cfg.get("cache_dir")
        if cache is not None and not isinstance(cache, str):
            raise ConfigError(f"{p}.cache_dir = {cache!r}: expected a directory path or null")
        values["cache_dir"] = None if cache is None else Path(cache)
        return cls(**values)

    def decomposition(self) -> DecompositionSettings:
        return DecompositionSettings(
            threshold=self.decomposition_threshold,
            max_hulls=self.max_hulls,
            max_hull_vertices=self.max_hull_vertices,
            seed=self.seed,
        )

    def T_world_home(self, obj: ObjectModel) -> np.ndarray:
        """(4, 4) the palm's start pose above ``obj`` (which stands at the origin)."""
        lo, hi = np.asarray(obj.mesh.bounds, dtype=np.float64)
        T = np.eye(4)
        T[:3, :3] = Rotation.from_euler("xyz", self.home_rpy).as_matrix()
        T[:3, 3] = np.array([0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), hi[2]]) + np.asarray(self.home_position)
        return T


class MujocoTwin:
    """The twin driver (module docstring) of ``hand`` holding ``obj``, functional finger ``finger``."""

    name = "mujoco_twin"
    frame = "world"

    def __init__(self, hand: HandModel, obj: ObjectModel, finger: str, settings: TwinSettings) -> None:
        self.hand = hand
        self.settings = settings
        self.joint_names = tuple(hand.joint_names)
        parts = convex_decomposition(obj, settings.decomposition(), settings.cache_dir)
        self.scene = SceneSpec(
            hand_model_path=hand.meta.model_path,
            joint_names=self.joint_names,
            palm_body=hand.meta.palm.body,
            parts=tuple(parts),
            mass=obj.mass,
            friction=obj.friction,
            timestep=settings.timestep,
            # The tool stands on a table (its lowest point 0.5 mm above it), so a failed grasp drops it there
            # instead of into an endless fall.
            table_z=float(obj.mesh.bounds[0][2]) - TABLE_GAP,
        ).build()
        check_actuation(self.scene, hand)
        self.rollout = Rollout(self.scene)
        self.region = functional_region(obj, settings.region_tolerance, settings.seed)
        self.t_object = np.asarray(obj.function_direction, dtype=np.float64)
        self.finger_geoms = self._finger_geoms(hand, finger)

        a0 = torch.clamp(torch.zeros(hand.n_dof, dtype=hand.dtype), hand.a_lower, hand.a_upper)
        self.q_home = hand.joints_from_dofs(a0).detach().cpu().numpy()
        self.T_home = settings.T_world_home(obj)
        self.rollout.reset(self.T_home, self.q_home, self.scene.actuator_length @ self.q_home, hold=True)
        self.rollout.gravity(True)
        self.data = self.rollout.data
        self._com0 = self.data.xipos[self.scene.object_body].copy()
        self._T_target = self.T_home.copy()
        self._T_from = self.T_home.copy()
        self._T_applied = self.T_home.copy()
        self._ctrl_to = self.data.ctrl.copy()
        self._ctrl_from = self._ctrl_to.copy()
        self._t0: float | None = None
        self._free = False
        self.released = False
        self.dropped_time = 0.0
        self.press_force = 0.0
        self.press_force_max = 0.0
        self.press_force_peak = 0.0
        self.lift_max = 0.0
        self._next_check = 0.0

    def _finger_geoms(self, hand: HandModel, finger: str) -> tuple[int, ...]:
        """Geoms of the links moved by the functional finger's own DOF (as the simulate stage counts the press)."""
        C = hand.coupling.detach().cpu().numpy()
        own_joints = np.any(C[:, hand.own_dofs(finger)] != 0, axis=1)
        moves = hand.tree.moves.detach().cpu().numpy()
        links = [hand.tree.body_names[b] for b in range(1, len(hand.tree.body_names)) if moves[b, own_joints].any()]
        return tuple(sorted(self.scene.body_geoms(links)))

    # --- the Driver interface --------------------------------------------------------------------
    def read(self) -> DriverState:
        d, s = self.data, self.scene
        T = np.eye(4)
        T[:3, :3] = d.xmat[s.palm_body].reshape(3, 3)
        T[:3, 3] = d.xpos[s.palm_body]
        return DriverState(
            q=d.qpos[s.hand_qpos].copy(),
            qd=d.qvel[s.hand_dof].copy(),
            effort=d.qfrc_actuator[s.hand_dof].copy(),
            T_world_palm=T,
        )

    def command(self, q: np.ndarray, T_world_palm: np.ndarray, free: bool) -> None:
        rising = T_world_palm[2, 3] > self._T_target[2, 3] + 1e-9
        if rising and not self.released and self.touching_bodies() >= self.settings.release_contacts:
            self.data.eq_active[self.scene.object_hold] = 0  # the hand carries the tool off its fixture
            self.released = True
        self._ctrl_from = self.data.ctrl.copy()  # from what the servos follow now
        self._ctrl_to = self.scene.actuator_length @ np.asarray(q, dtype=np.float64)
        self._T_from = self._T_applied
        self._T_target = np.array(T_world_palm, dtype=np.float64)
        if free != self._free:
            self.rollout.contacts(not free)
            self._free = free

    def _setpoints(self, s: float) -> None:
        """Actuator targets and wrist target the fraction ``s`` in [0, 1] of the way from the previous command to
        the latest (linear; the rotation by normalised quaternion interpolation, exact enough over one tick)."""
        self.data.ctrl[:] = self._ctrl_from + s * (self._ctrl_to - self._ctrl_from)
        A, B = self._T_from, self._T_target
        if s >= 1.0 or np.array_equal(A, B):
            self.rollout.set_wrist(B)
            self._T_applied = B
            return
        qa, qb = Rotation.from_matrix(A[:3, :3]).as_quat(), Rotation.from_matrix(B[:3, :3]).as_quat()
        if qa @ qb < 0:
            qb = -qb
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(qa + s * (qb - qa)).as_matrix()
        T[:3, 3] = A[:3, 3] + s * (B[:3, 3] - A[:3, 3])
        self.rollout.set_wrist(T)
        self._T_applied = T

    def advance(self, now: float) -> None:
        """Step the physics up to ``now`` (module docstring). The setpoints move from the previous command's to the
        latest over the steps (as a servo's interpolator does), so a late tick is no step change."""
        if self._t0 is None:
            self._t0 = now
        target = now - self._t0 - self.dropped_time
        dt = self.rollout.dt
        behind = target - self.data.time
        if behind > self.settings.max_lag:
            self.dropped_time += behind - self.settings.max_lag
            target = now - self._t0 - self.dropped_time
        steps = max(0, int(np.ceil((target - self.data.time) / dt - 0.5)))
        for k in range(steps):
            self._setpoints((k + 1) / steps)
            self.rollout.step("twin")
            if self.data.time >= self._next_check:
                self._next_check = self.data.time + CHECK_INTERVAL
                self._measure()

    def _measure(self) -> None:
        self.press_force = self.rollout.press_force(self.finger_geoms, self.region, self.t_object)
        self.press_force_max = max(self.press_force_max, self.press_force)
        self.press_force_peak = max(self.press_force_peak, self.press_force)
        self.lift_max = max(self.lift_max, self.lift())

    def object_pose(self) -> np.ndarray:
        d, b = self.data, self.scene.object_body
        T = np.eye(4)
        T[:3, :3] = d.xmat[b].reshape(3, 3)
        T[:3, 3] = d.xpos[b]
        return T

    def diagnostics(self) -> dict[str, float | int | bool | str]:
        """The twin's figures (module docstring); starts a new window for ``press_force_peak_n``."""
        peak, self.press_force_peak = self.press_force_peak, self.press_force
        return {
            "sim_time_s": float(self.data.time),
            "dropped_time_s": float(self.dropped_time),
            "object_released": self.released,
            "object_lift_m": self.lift(),
            "object_lift_max_m": self.lift_max,
            "hand_object_bodies": self.touching_bodies(),
            "press_force_n": float(self.press_force),
            "press_force_peak_n": float(peak),
            "press_force_max_n": float(self.press_force_max),
        }

    def close(self) -> None:
        pass

    # --- measurements ----------------------------------------------------------------------------
    def lift(self) -> float:
        """Height of the tool's centre of mass above its start, metres."""
        return float(self.data.xipos[self.scene.object_body][2] - self._com0[2])

    def touching_bodies(self) -> int:
        """Distinct hand bodies in contact with the tool."""
        d, s, m = self.data, self.scene, self.scene.model
        bodies = set()
        for i in range(d.ncon):
            c = d.contact[i]
            if c.geom1 in s.hand_geoms and c.geom2 in s.object_geoms:
                bodies.add(int(m.geom_bodyid[c.geom1]))
            elif c.geom2 in s.hand_geoms and c.geom1 in s.object_geoms:
                bodies.add(int(m.geom_bodyid[c.geom2]))
        return len(bodies)

