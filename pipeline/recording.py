"""Rerun recordings (.rrd) of a run, for scrubbing through approach points and palm placements.

:func:`record_heatmap` writes one file with its own :class:`rerun.RecordingStream` (so
several recordings in one process never collide). Open it with ``rerun <file>.rrd``.

Entities (object frame, metres):

* ``object/heatmap``: the object's surface, finely subdivided
  (:func:`pipeline.heatmap_surface.heatmap_surface`), coloured by the full heatmap (blue scale of
  :mod:`pipeline.figures`); ``object/refined``: a copy coloured red by the refined
  heatmap (grey outside the selected region); ``object/functional_point`` and
  ``object/function_direction`` (an arrow along t onto the point).
* ``points``: the approach points coloured by normalised score (yellow to red;
  unreachable grey); ``normals``: their outward normals.
* ``summary/{sample,reach,cluster,timeline}``: text logs of the stage summaries.
* On the sequence timeline ``point`` (reachable points by descending score):
  ``placement/palm``, the palm body's pose (Transform3D, with axes); under it
  ``placement/palm/hand/{capsules,boxes,ellipsoids,cylinders,meshes}``, the hand's
  collision geoms at that placement and finger configuration; ``placement/point``, the
  approach point; ``placement/info``, a text line on the placement.

With the plan stage's :class:`~stages.artifacts.Grasps` (``grasps=``):

* ``plan/attempt_<a>/chain_<c>/energy``: each annealing chain's current hybrid energy (GraspIt's
  mm equivalents) as a scalar series on the sequence timeline ``round`` (the traced annealing
  rounds, ``Grasps.trace_round``); rounds before a chain's first legal state are left out.
* ``object/combined``: the subdivided surface coloured as the PNG figures (full heatmap blue, selected region red).
* On the sequence timeline ``grasp`` (0 = :meth:`Grasps.best_index`, then the other functional
  grasps and the rest by energy, at most :data:`MAX_GRASPS`): ``grasp/palm``, the palm body's pose;
  under it ``grasp/palm/hand/...`` and ``grasp/palm/finger/...`` (the functional finger, orange),
  the hand's collision geoms at the grasp's joints; ``grasp/info``, the grasp's caption
  (:func:`pipeline.figures.grasp_caption`); with ``contact_distance``, ``grasp/contacts``, the grasp's
  contacts (:func:`pipeline.contact_report.grasp_contacts`) as magenta arrows pushing onto the surface
  (tips on the contact points, object frame), labelled by link.
* ``summary/plan``: the plan stage's summary.
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.contact_report import grasp_contacts, grasp_joint_values
from pipeline.figures import (
    BLUE_HIGH,
    BLUE_LOW,
    CONTACT_RGBA,
    FUNCTIONAL_FINGER_RGBA,
    MARK_RGBA,
    RED_HIGH,
    RED_LOW,
    color_scale,
    finger_bodies,
    grasp_caption,
    heatmap_face_groups,
)
from pipeline.heatmap_surface import HeatmapSurface, heatmap_surface
from pipeline.posed_hand import PosedGeom, hand_joint_values, posed_hand_geoms
from stages.artifacts import REACH_OUTCOMES, ApproachSamples, Grasps, Heatmap, ReachMap
from stages.hand_model import HandModel
from stages.object_model import ObjectModel

#: At most this many placements go on the ``point`` timeline (keeps files to a few MB).
MAX_PLACEMENTS = 200
#: Colours of approach points: yellow (score 0) to red (score 1); unreachable grey.
POINT_LOW = (1.0, 0.88, 0.25)
POINT_HIGH = (0.75, 0.05, 0.05)
UNREACHABLE = (0.55, 0.55, 0.55)
#: Refined copy outside the selected region.
OUTSIDE = (0.82, 0.82, 0.82)
HAND_RGBA = (0.45, 0.45, 0.5, 0.6)
TIMELINE = "point"
#: Timeline of the annealing traces (the traced rounds) and of the best grasps (0, 1, ...).
TRACE_TIMELINE = "round"
GRASP_TIMELINE = "grasp"
#: At most this many planned grasps go on the ``grasp`` timeline.
MAX_GRASPS = 10


def energy_entity(attempt: int, chain: int) -> str:
    """Entity path of one annealing chain's energy series."""
    return f"plan/attempt_{attempt}/chain_{chain}/energy"


def grasp_order(grasps: Grasps, max_grasps: int = MAX_GRASPS) -> np.ndarray:
    """Grasp rows to show: functional grasps by ascending energy, then the others by energy, at most
    ``max_grasps``. The first is :meth:`Grasps.best_index`."""
    energy = np.asarray(grasps.energy, dtype=np.float64)
    order = np.lexsort((np.arange(len(energy)), energy, ~np.asarray(grasps.success, dtype=bool)))
    return order[: max(0, int(max_grasps))]


def rgba8(rgb: np.ndarray, alpha: float = 1.0) -> np.ndarray:
    """uint8 RGBA (n, 4) of RGB (n, 3) in [0, 1]."""
    rgb = np.atleast_2d(np.asarray(rgb, dtype=np.float64))
    out = np.concatenate([rgb, np.full((len(rgb), 1), alpha)], axis=1)
    return np.round(255 * np.clip(out, 0.0, 1.0)).astype(np.uint8)


def _quat_xyzw(R: np.ndarray) -> rr.Quaternion:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R, dtype=np.float64).ravel())
    w, x, y, z = q
    return rr.Quaternion(xyzw=[x, y, z, w])


def point_colors(reach: ReachMap) -> np.ndarray:
    """uint8 RGBA (N, 4) of the approach points: yellow-to-red by normalised score, unreachable grey."""
    rgb = color_scale(np.asarray(reach.score_normalised), POINT_LOW, POINT_HIGH)
    rgb[~np.asarray(reach.reachable, dtype=bool)] = UNREACHABLE
    return rgba8(rgb)


def placement_order(reach: ReachMap, max_placements: int = MAX_PLACEMENTS) -> np.ndarray:
    """Indices of the reachable points by descending normalised score (ties by index), at most ``max_placements``."""
    idx = np.nonzero(np.asarray(reach.reachable, dtype=bool))[0]
    order = idx[np.argsort(-np.asarray(reach.score_normalised)[idx], kind="stable")]
    return order[: max(0, int(max_placements))]


def log_geoms(
    rec: rr.RecordingStream,
    entity: str,
    geoms: list[PosedGeom],
    rgba: tuple[float, float, float, float] = HAND_RGBA,
) -> None:
    """Log posed geoms (poses in the parent entity's frame) as rerun primitives, one entity per kind."""
    by_kind: dict[str, list[PosedGeom]] = defaultdict(list)
    kinds = {
        mujoco.mjtGeom.mjGEOM_CAPSULE: "capsules",
        mujoco.mjtGeom.mjGEOM_BOX: "boxes",
        mujoco.mjtGeom.mjGEOM_SPHERE: "ellipsoids",
        mujoco.mjtGeom.mjGEOM_ELLIPSOID: "ellipsoids",
        mujoco.mjtGeom.mjGEOM_CYLINDER: "cylinders",
        mujoco.mjtGeom.mjGEOM_MESH: "meshes",
    }
    for g in geoms:
        by_kind[kinds[mujoco.mjtGeom(g.type)]].append(g)
    color = rgba8(np.array(rgba[:3]), rgba[3])[0]
    solid = rr.components.FillMode.Solid
    for kind, items in by_kind.items():
        quats = [_quat_xyzw(g.T[:3, :3]) for g in items]
        centers = np.array([g.T[:3, 3] for g in items])
        labels = [g.name for g in items]
        path = f"{entity}/{kind}"
        if kind == "capsules":
            # Rerun capsules start at their translation and run along local +z.
            half = np.array([g.size[1] for g in items])
            axes = np.array([g.T[:3, 2] for g in items])
            rec.log(
                path,
                rr.Capsules3D(
                    lengths=2 * half,
                    radii=[g.size[0] for g in items],
                    translations=centers - axes * half[:, None],
                    quaternions=quats,
                    colors=color,
                    labels=labels,
                    show_labels=False,
                ),
            )
        elif kind == "boxes":
            rec.log(
                path,
                rr.Boxes3D(
                    half_sizes=[g.size for g in items],
                    centers=centers,
                    quaternions=quats,
                    colors=color,
                    fill_mode=solid,
                    labels=labels,
                    show_labels=False,
                ),
            )
        elif kind == "ellipsoids":
            half_sizes = [
                np.full(3, g.size[0]) if g.type == mujoco.mjtGeom.mjGEOM_SPHERE else g.size for g in items
            ]
            rec.log(
                path,
                rr.Ellipsoids3D(
                    half_sizes=half_sizes,
                    centers=centers,
                    quaternions=quats,
                    colors=color,
                    fill_mode=solid,
                    labels=labels,
                    show_labels=False,
                ),
            )
        elif kind == "cylinders":
            rec.log(
                path,
                rr.Cylinders3D(
                    lengths=[2 * g.size[1] for g in items],
                    radii=[g.size[0] for g in items],
                    centers=centers,
                    quaternions=quats,
                    colors=color,
                    fill_mode=solid,
                    labels=labels,
                    show_labels=False,
                ),
            )
        else:
            vertices, faces, offset = [], [], 0
            for g in items:
                assert g.vertices is not None and g.faces is not None
                vertices.append(g.vertices @ g.T[:3, :3].T + g.T[:3, 3])
                faces.append(g.faces + offset)
                offset += len(g.vertices)
            rec.log(
                path,
                rr.Mesh3D(vertex_positions=np.concatenate(vertices), triangle_indices=np.concatenate(faces),
                          albedo_factor=color),
            )


def record_heatmap(
    path: str | Path,
    obj: ObjectModel,
    samples: ApproachSamples,
    reach: ReachMap,
    heatmap: Heatmap,
    hand: HandModel,
    *,
    grasps: Grasps | None = None,
    contact_distance: float | None = None,
    max_placements: int = MAX_PLACEMENTS,
    max_grasps: int = MAX_GRASPS,
    application_id: str = "funcgrasp",
) -> Path:
    """Write a rerun recording of the approach heatmap and the palm placements.

    Static: the object coloured by the full heatmap (``object/heatmap``) and by the refined
    heatmap (``object/refined``), the functional point and t, the approach points
    coloured by score with their normals, and text summaries. On the sequence timeline
    ``point`` (0, 1, ... over the reachable points by descending normalised score),
    each placement: the palm body's pose and axes and the hand's collision geoms at that
    palm pose and the point's finger configuration (other joints at 0, clamped to their
    range). Only the best ``max_placements`` (default 200) reachable points are placed,
    which keeps files at a few MB. With ``grasps`` (the plan stage's result on the same object
    and hand), also each annealing chain's energy over the rounds and the best ``max_grasps``
    grasps posed on the object (see the module docstring for the entities).

    Args:
        path: the .rrd file to write (its folder is created; nothing else is written).
        obj: the object; its mesh's vertices must match the heatmap's vertex arrays.
        samples: approach points and normals (N).
        reach: reach result over the same N points.
        heatmap: cluster result over the same N points.
        hand: the hand of ``reach``.
        grasps: the plan stage's result (optional).
        contact_distance: with ``grasps``, each grasp's contacts are logged too (the plan's contact
            distance, metres; None: no contacts).
        max_placements: most placements on the timeline.
        max_grasps: most grasps on the ``grasp`` timeline.
        application_id: rerun application id.

    Returns:
        The written path.

    Raises:
        ValueError: the inputs' sizes disagree, or ``grasps`` are of another object or hand.
    """
    n = len(samples.points)
    for name, arr in (("reach.reachable", reach.reachable), ("heatmap.point_score", heatmap.point_score)):
        if len(arr) != n:
            raise ValueError(f"{name} has {len(arr)} points: expected {n}, as many as the approach samples")
    n_vertices = len(obj.mesh.vertices)
    for name in ("vertex_score", "vertex_refined"):
        shape = np.asarray(getattr(heatmap, name)).shape
        if shape != (n_vertices,):
            raise ValueError(f"heatmap.{name} has shape {shape}: expected ({n_vertices},), one per mesh vertex")
    if grasps is not None:
        if grasps.hand_name != hand.name or grasps.object_name != obj.name:
            raise ValueError(
                f"grasps are of {grasps.object_name!r} x {grasps.hand_name!r}: expected {obj.name!r} x {hand.name!r}"
            )
        trace = np.asarray(grasps.trace_energy)
        if trace.ndim != 3 or trace.shape[2] != len(grasps.trace_round):
            raise ValueError(
                f"grasps.trace_energy has shape {trace.shape}: expected (attempts, chains, "
                f"{len(grasps.trace_round)}), one value per traced round"
            )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    rec = rr.RecordingStream(application_id=application_id)
    rec.save(path, default_blueprint=_blueprint(grasps is not None))
    try:
        surface = heatmap_surface(obj.mesh, samples, heatmap)
        _log_all(rec, obj, surface, samples, reach, heatmap, hand, max_placements)
        if grasps is not None:
            _log_plan(rec, obj, surface, hand, grasps, max_grasps, samples, contact_distance)
        rec.flush()
    finally:
        rec.disconnect()
    return path


def _blueprint(with_plan: bool) -> rrb.Blueprint:
    """The viewer layout: the object copies overlap, so each 3D view shows one of them."""
    heatmap_view = rrb.Spatial3DView(
        origin="/",
        contents=["+ /**", "- /object/refined", "- /object/combined", "- /grasp/**", "- /plan/**"],
        name="heatmap and placements",
    )
    refined_view = rrb.Spatial3DView(
        origin="/",
        contents=["+ /object/**", "- /object/heatmap", "- /object/combined", "+ /placement/**"],
        name="refined region",
    )
    if not with_plan:
        return rrb.Blueprint(
            rrb.Horizontal(
                heatmap_view,
                refined_view,
                rrb.Vertical(
                    rrb.TextLogView(origin="/summary", name="summary"),
                    rrb.TextLogView(origin="/placement", name="placement"),
                ),
                column_shares=[2, 2, 1],
            )
        )
    grasp_view = rrb.Spatial3DView(
        origin="/",
        contents=["+ /object/**", "- /object/heatmap", "- /object/refined", "+ /grasp/**"],
        name="best grasps (timeline 'grasp')",
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(heatmap_view, refined_view),
            grasp_view,
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/plan", name="annealing energy (timeline 'round')"),
                rrb.TextLogView(origin="/summary", name="summary"),
                rrb.TextLogView(origin="/placement", name="placement"),
                rrb.TextLogView(origin="/grasp", name="grasp"),
            ),
            column_shares=[2, 2, 1.5],
        )
    )


def _log_plan(
    rec: rr.RecordingStream,
    obj: ObjectModel,
    surface: HeatmapSurface,
    hand: HandModel,
    grasps: Grasps,
    max_grasps: int,
    samples: ApproachSamples,
    contact_distance: float | None,
) -> None:
    """Annealing traces, the combined heatmap mesh and the best grasps, with their contacts when
    ``contact_distance`` is given (see the module docstring)."""
    # The object as in the PNG figures: the face colours of heatmap_face_groups, on split faces.
    faces = surface.faces
    vertices = np.asarray(surface.vertices, dtype=np.float32)[faces.ravel()]
    colors = np.zeros((len(faces), 4), dtype=np.uint8)
    for group in heatmap_face_groups(faces, surface.score, surface.refined):
        colors[group.faces] = rgba8(np.array(group.rgba[:3]))[0]
    rec.log(
        "object/combined",
        rr.Mesh3D(
            vertex_positions=vertices,
            triangle_indices=np.arange(len(vertices), dtype=np.uint32).reshape(-1, 3),
            vertex_colors=np.repeat(colors, 3, axis=0),
        ),
        static=True,
    )
    rec.log("summary/plan", rr.TextLog(grasps.summary(), level="INFO"), static=True)

    trace = np.asarray(grasps.trace_energy, dtype=np.float64)
    rounds = np.asarray(grasps.trace_round, dtype=np.int64)
    for a in range(trace.shape[0]):
        for c in range(trace.shape[1]):
            entity = energy_entity(a, c)
            rec.log(entity, rr.SeriesLines(names=f"attempt {a} chain {c}"), static=True)
            ok = np.isfinite(trace[a, c])
            if ok.any():
                rec.send_columns(
                    entity,
                    indexes=[rr.TimeColumn(TRACE_TIMELINE, sequence=rounds[ok])],
                    columns=rr.Scalars.columns(scalars=trace[a, c, ok]),
                )

    diag = float(np.linalg.norm(obj.mesh.extents))
    axes = rr.TransformAxes3D(axis_length=0.1 * diag)
    bodies = finger_bodies(hand, grasps.finger)
    for k, i in enumerate(grasp_order(grasps, max_grasps)):
        rec.set_time(GRASP_TIMELINE, sequence=k)
        T = np.asarray(grasps.T_object_palm[i], dtype=np.float64)
        rec.log("grasp/palm", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), axes)
        geoms = posed_hand_geoms(hand, grasp_joint_values(hand, grasps, int(i)), np.eye(4))
        log_geoms(rec, "grasp/palm/hand", [g for g in geoms if g.body not in bodies])
        log_geoms(rec, "grasp/palm/finger", [g for g in geoms if g.body in bodies], FUNCTIONAL_FINGER_RGBA)
        rec.log("grasp/info", rr.TextLog("; ".join(grasp_caption(obj, hand, grasps, int(i)))))
        if contact_distance is not None:
            contacts = grasp_contacts(hand, samples, grasps, int(i), contact_distance)
            push = np.array([c.push for c in contacts]).reshape(-1, 3)
            tips = np.array([c.point for c in contacts]).reshape(-1, 3)
            rec.log("grasp/contacts", rr.Arrows3D(
                origins=tips - 0.1 * diag * push, vectors=0.1 * diag * push, colors=[CONTACT_RGBA[:3]],
                labels=[c.link for c in contacts],
            ))


def log_function_marks(rec: rr.RecordingStream, obj: ObjectModel, root: str, diag: float) -> None:
    """Log the functional point and the direction t (static, object frame) under ``root``; ``diag`` (m),
    the mesh's bounding-box diagonal, scales the marks."""
    p = np.asarray(obj.functional_point, dtype=np.float64)
    t = np.asarray(obj.function_direction, dtype=np.float64)
    mark = rgba8(np.array(MARK_RGBA[:3]))
    rec.log(f"{root}/functional_point", rr.Points3D([p], radii=0.012 * diag, colors=mark), static=True)
    length = 0.16 * diag
    rec.log(
        f"{root}/function_direction",
        rr.Arrows3D(origins=[p - length * t], vectors=[length * t], colors=mark, labels=["t"]),
        static=True,
    )


def _log_all(
    rec: rr.RecordingStream,
    obj: ObjectModel,
    surface: HeatmapSurface,
    samples: ApproachSamples,
    reach: ReachMap,
    heatmap: Heatmap,
    hand: HandModel,
    max_placements: int,
) -> None:
    mesh = obj.mesh
    vertices = np.asarray(surface.vertices, dtype=np.float32)
    faces = np.asarray(surface.faces, dtype=np.uint32)
    normals = np.asarray(surface.normals, dtype=np.float32)
    diag = float(np.linalg.norm(mesh.extents))
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    blue = rgba8(color_scale(surface.score, BLUE_LOW, BLUE_HIGH))
    refined = surface.refined
    red_rgb = color_scale(refined, RED_LOW, RED_HIGH)
    red_rgb[~(refined > 0)] = OUTSIDE
    for entity, colors in (("object/heatmap", blue), ("object/refined", rgba8(red_rgb))):
        rec.log(
            entity,
            rr.Mesh3D(vertex_positions=vertices, triangle_indices=faces, vertex_normals=normals, vertex_colors=colors),
            static=True,
        )
    log_function_marks(rec, obj, "object", diag)

    points = np.asarray(samples.points, dtype=np.float64)
    colors = point_colors(reach)
    labels = [
        f"{i}: score {s:.2f}, {REACH_OUTCOMES[o]}"
        for i, (s, o) in enumerate(zip(np.asarray(reach.score_normalised), np.asarray(reach.outcome), strict=True))
    ]
    rec.log(
        "points",
        rr.Points3D(points, radii=0.004 * diag, colors=colors, labels=labels, show_labels=False),
        static=True,
    )
    rec.log(
        "normals",
        rr.Arrows3D(origins=points, vectors=0.04 * diag * np.asarray(samples.normals), colors=colors,
                    radii=0.001 * diag),
        static=True,
    )
    # Static data keeps one value per entity, so each summary line has its own entity.
    for name, line in (("sample", samples.summary()), ("reach", reach.summary()), ("cluster", heatmap.summary())):
        rec.log(f"summary/{name}", rr.TextLog(line, level="INFO"), static=True)

    order = placement_order(reach, max_placements)
    n_reach = int(np.sum(reach.reachable))
    rec.log(
        "summary/timeline",
        rr.TextLog(
            f"timeline '{TIMELINE}': {len(order)} of {n_reach} reachable points by descending score"
            + ("" if len(order) == n_reach else f" (the best {len(order)})"),
            level="INFO",
        ),
        static=True,
    )
    axes = rr.TransformAxes3D(axis_length=0.1 * diag)
    refined_point = np.asarray(heatmap.point_refined, dtype=np.float64)
    region = np.asarray(heatmap.region, dtype=bool)
    for k, i in enumerate(order):
        rec.set_time(TIMELINE, sequence=k)
        T = np.asarray(reach.T_object_palm[i], dtype=np.float64)
        rec.log("placement/palm", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), axes)
        q = hand_joint_values(hand, reach, int(i))
        log_geoms(rec, "placement/palm/hand", posed_hand_geoms(hand, q, np.eye(4)))
        rec.log("placement/point", rr.Points3D([points[i]], radii=0.008 * diag, colors=colors[i]))
        joints = ", ".join(f"{nm} {v:.2f}" for nm, v in zip(reach.joint_names, reach.finger_joints[i], strict=True))
        rec.log(
            "placement/info",
            rr.TextLog(
                f"point {i}: score {reach.score_normalised[i]:.3f} (raw {reach.score[i]:.4g} m/rad), "
                f"refined {refined_point[i]:.3f}{' in region' if region[i] else ''}, "
                f"pad error {1000 * reach.position_error[i]:.1f} mm / {np.degrees(reach.angle_error[i]):.1f} deg; "
                f"{joints} rad"
            ),
        )
