"""Offscreen PNG figures of a run, rendered with MuJoCo (EGL; Mesa llvmpipe on CPU machines).

:func:`render_heatmap` draws the paper's Fig. 5 (left column): the object coloured by the
full approach heatmap (blue scale) with the refined, selected region in red, the
functional point and function direction t, and optionally the hand posed at the best
point of the selected region, from two opposite views side by side.

The scene is built programmatically with :class:`mujoco.MjSpec`. MuJoCo has no
per-vertex colours, so the object's faces are split into colour bins, one mesh geom
(with its own rgba) per bin. The hand is drawn by posing its model with
``mj_kinematics`` and copying each geom, at its object-frame pose, into the scene
(:func:`pipeline.posed_hand.posed_hand_geoms`).

Frames: everything is drawn in the object frame (metres). ``ReachMap.T_object_palm[i]``
is the pose of the hand's palm body (the MJCF root body) in the object frame.
"""

from __future__ import annotations

import os

# MuJoCo picks its GL backend from MUJOCO_GL when it is first imported: EGL renders
# offscreen without a display (Mesa llvmpipe on CPU machines). The variables are
# restored below, so child processes (e.g. the CLI run by tests) see the caller's environment.
_ENV_BEFORE = {key: os.environ.get(key) for key in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
os.environ.setdefault("MUJOCO_GL", "egl")
#: GL backend of the figures: the caller's MUJOCO_GL, else EGL.
GL_BACKEND = os.environ["MUJOCO_GL"].lower().strip()

import math  # noqa: E402
from collections.abc import Sequence  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from PIL import Image, ImageDraw, ImageFont  # noqa: E402

from pipeline.contact_report import GraspContact, grasp_joint_values  # noqa: E402
from pipeline.heatmap_surface import HeatmapSurface, heatmap_surface, mesh_surface  # noqa: E402
from pipeline.posed_hand import PosedGeom, hand_joint_values, posed_hand_geoms  # noqa: E402
from stages.artifacts import ApproachSamples, Grasps, Heatmap, ReachMap, SimResults, format_epsilon  # noqa: E402
from stages.hand_model import HandModel  # noqa: E402
from stages.object_model import ObjectModel  # noqa: E402


def _restore_env() -> None:
    """Unset the GL variables this module (or mujoco.egl, which sets PYOPENGL_PLATFORM) added."""
    for key, value in _ENV_BEFORE.items():
        if value is None:
            os.environ.pop(key, None)


_restore_env()

#: Heatmap colour scale (RGB in [0, 1]): light grey-blue for score 0, deep blue for 1.
BLUE_LOW = (0.80, 0.84, 0.90)
BLUE_HIGH = (0.03, 0.12, 0.58)
#: Refined-region colour scale: light red for low refined score, deep red for 1.
RED_LOW = (1.00, 0.50, 0.40)
RED_HIGH = (0.62, 0.00, 0.02)
#: Functional point and direction t (green, so it is neither heatmap blue nor region red).
MARK_RGBA = (0.10, 0.72, 0.22, 1.0)
#: The hand, translucent grey.
HAND_RGBA = (0.50, 0.50, 0.53, 0.45)
#: Marker of the best placement's approach point (dark grey).
POINT_RGBA = (0.15, 0.15, 0.15, 1.0)
#: Number of colour bins of the full heatmap and of the refined region.
HEATMAP_BINS = 16
REFINED_BINS = 8
#: Vertical field of view of the cameras, degrees.
FOVY = 35.0
BACKGROUND = (1.0, 1.0, 1.0)


# ----------------------------------------------------------------------------------------------
# Colours


def color_scale(values: np.ndarray, low: Sequence[float], high: Sequence[float]) -> np.ndarray:
    """Linear colour scale: RGB (n, 3) in [0, 1] of ``values`` (n,) clipped to [0, 1]."""
    v = np.clip(np.nan_to_num(np.asarray(values, dtype=np.float64)), 0.0, 1.0)[:, None]
    return (1.0 - v) * np.asarray(low, dtype=np.float64) + v * np.asarray(high, dtype=np.float64)


def face_values(vertex_values: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Per-face values (F,): the mean of each face's three vertex values."""
    return np.asarray(vertex_values, dtype=np.float64)[np.asarray(faces)].mean(axis=1)


def refined_faces(vertex_refined: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(F,) bool: faces of the refined (selected) region, whose mean refined vertex score is > 0."""
    return face_values(vertex_refined, faces) > 0.0


def display_surface(obj: ObjectModel, heatmap: Heatmap | None, samples: ApproachSamples | None) -> HeatmapSurface:
    """The surface a figure colours: with ``samples``, the heatmap on the finely subdivided mesh
    (:func:`pipeline.heatmap_surface.heatmap_surface`); without, the stage's per-vertex values on the
    object's own mesh, whose long faces show them coarsely.

    Raises:
        ValueError: the heatmap's arrays do not match the mesh or the approach points.
    """
    own = mesh_surface(obj.mesh, heatmap)  # checks the vertex arrays against this object's mesh
    if heatmap is None or samples is None:
        return own
    return heatmap_surface(obj.mesh, samples, heatmap)


@dataclass(frozen=True)
class FaceGroup:
    """Faces of the object drawn in one colour: ``faces`` (k,) face ids, ``rgba`` (4,), of the refined region or not."""

    faces: np.ndarray
    rgba: tuple[float, float, float, float]
    refined: bool = False


def heatmap_face_groups(
    faces: np.ndarray,
    vertex_score: np.ndarray,
    vertex_refined: np.ndarray,
    heatmap_bins: int = HEATMAP_BINS,
    refined_bins: int = REFINED_BINS,
) -> list[FaceGroup]:
    """Split the object's faces into colour bins: the full heatmap in blue, the refined region in red.

    Args:
        faces: (F, 3) mesh faces.
        vertex_score: (V,) full normalised heatmap on the vertices, in [0, 1].
        vertex_refined: (V,) refined heatmap on the vertices (0 outside the selected region).
        heatmap_bins: blue bins over [0, 1].
        refined_bins: red bins over [0, 1].

    Returns:
        Non-empty groups; faces of the refined region (:func:`refined_faces`) are red, the rest blue.
    """
    groups: list[FaceGroup] = []
    red = refined_faces(vertex_refined, faces)
    for is_red, mask, values, n, low, high in (
        (False, ~red, face_values(vertex_score, faces), heatmap_bins, BLUE_LOW, BLUE_HIGH),
        (True, red, face_values(vertex_refined, faces), refined_bins, RED_LOW, RED_HIGH),
    ):
        bins = np.minimum((np.clip(values, 0.0, 1.0) * n).astype(np.int64), n - 1)
        for b in range(n):
            ids = np.nonzero(mask & (bins == b))[0]
            if ids.size:
                r, g, bl = color_scale(np.array([b / max(n - 1, 1)]), low, high)[0]
                groups.append(FaceGroup(ids, (float(r), float(g), float(bl), 1.0), is_red))
    return groups


def best_point(heatmap: Heatmap, reach: ReachMap | None = None) -> int | None:
    """Index of the best approach point: highest ``point_refined``, else highest reachable score.

    Returns None when no point has a refined score and (without ``reach``, or with no
    reachable point) there is nothing to fall back on.
    """
    refined = np.asarray(heatmap.point_refined, dtype=np.float64)
    if refined.size and float(refined.max()) > 0.0:
        return int(np.argmax(refined))
    if reach is not None and bool(np.any(reach.reachable)):
        score = np.where(reach.reachable, np.asarray(reach.score_normalised, dtype=np.float64), -np.inf)
        return int(np.argmax(score))
    return None


# ----------------------------------------------------------------------------------------------
# Scene


def _rotation_to_quat(R: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=np.float64).ravel())
    return quat


def frame_from_z(z: np.ndarray) -> np.ndarray:
    """A rotation (3, 3) whose z column is the unit vector ``z``."""
    z = z / np.linalg.norm(z)
    e = np.eye(3)[int(np.argmin(np.abs(z)))]
    x = e - (e @ z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _add_mesh(
    spec: mujoco.MjSpec, name: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None
) -> str:
    """Add a mesh asset: vertices (n, 3) m, faces (k, 3), optional vertex normals (n, 3).

    MuJoCo needs at least 4 vertices, so smaller meshes get unused extra vertices.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    while len(vertices) < 4:  # an unused extra vertex (a face centroid) keeps the mesh valid
        vertices = np.vstack([vertices, vertices[faces[0]].mean(axis=0) + 1e-7 * len(vertices)])
    mesh = spec.add_mesh()
    mesh.name = name
    mesh.uservert = vertices.ravel().tolist()
    mesh.userface = faces.ravel().tolist()
    if normals is not None and len(normals) == len(vertices):
        mesh.usernormal = np.asarray(normals, dtype=np.float64).ravel().tolist()
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL  # open surfaces (bins) have no volume
    return name


def _add_visual_geom(spec: mujoco.MjSpec, **kwargs: object) -> None:
    geom = spec.worldbody.add_geom(contype=0, conaffinity=0, **kwargs)
    geom.castshadow = False


@dataclass(frozen=True)
class View:
    """A camera: ``position`` (3,) m and rotation ``R`` (3, 3) (MuJoCo camera axes: x right, y up, -z forward)."""

    position: np.ndarray
    R: np.ndarray
    label: str


def view_axes(obj: ObjectModel) -> tuple[np.ndarray, list[tuple[np.ndarray, str]]]:
    """The up vector and two opposite viewing directions (from the target toward the camera).

    The object is seen across its thinnest bounding-box axis (its largest silhouette);
    the first view leans toward the functional part's outward normal so the part faces
    the camera, the second is the opposite side. Up is world +z when z is not the thin
    axis, else +y.
    """
    ext = np.asarray(obj.mesh.extents, dtype=np.float64)
    thin = int(np.argmin(ext))
    up = np.eye(3)[2] if thin != 2 else np.eye(3)[1]
    across = np.eye(3)[thin]
    part = obj.mesh.face_normals[obj.functional_faces] * obj.mesh.area_faces[obj.functional_faces, None]
    normal = part.sum(axis=0)
    if np.linalg.norm(normal) < 0.3 * float(obj.mesh.area_faces[obj.functional_faces].sum()):
        normal = -np.asarray(obj.function_direction, dtype=np.float64)
    normal = normal / np.linalg.norm(normal)
    side = 1.0 if normal @ across >= -0.2 else -1.0
    lean = normal - (normal @ across) * across - (normal @ up) * up
    d1 = side * across + 0.7 * lean + 0.35 * up
    d2 = -side * across - 0.7 * lean + 0.35 * up
    return up, [(d1 / np.linalg.norm(d1), "functional side"), (d2 / np.linalg.norm(d2), "opposite side")]


def fit_view(points: np.ndarray, direction: np.ndarray, up: np.ndarray, aspect: float, label: str) -> View:
    """A camera looking along ``-direction`` that frames all ``points`` (n, 3) with a margin.

    Args:
        points: points to keep in view, metres.
        direction: unit vector from the target toward the camera.
        up: approximate up vector.
        aspect: image width / height.
        label: the view's name.
    """
    z = direction / np.linalg.norm(direction)
    y = up - (up @ z) * z
    if np.linalg.norm(y) < 1e-6:
        y = frame_from_z(z)[:, 1]
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    px, py, pz = points @ x, points @ y, points @ z
    cx, cy = 0.5 * (px.max() + px.min()), 0.5 * (py.max() + py.min())
    center = cx * x + cy * y + float(np.mean(pz)) * z
    tan_y = math.tan(math.radians(FOVY) / 2)
    tan_x = tan_y * aspect
    rel = points - center
    margin = 1.08
    dist = max(
        float(np.max(np.abs(rel @ x) * margin / tan_x + rel @ z)),
        float(np.max(np.abs(rel @ y) * margin / tan_y + rel @ z)),
    )
    return View(center + dist * z, np.stack([x, y, z], axis=1), label)


def _scene(
    obj: ObjectModel,
    surface: HeatmapSurface,
    groups: list[FaceGroup],
    hand_geoms: list[PosedGeom],
    marker_point: np.ndarray | None,
    views: list[View],
    width: int,
    height: int,
    hand_colors: Sequence[Sequence[float]] | None = None,
    contacts: Sequence[GraspContact] = (),
) -> mujoco.MjModel:
    """Compile the figure's scene: object colour bins (faces of ``surface``), functional point and t, hand
    geoms, contacts, cameras.

    ``hand_colors`` (one RGBA per hand geom) defaults to :data:`HAND_RGBA` for all. Each of ``contacts``
    is a dot on the surface with a stick outside it along its push (:data:`CONTACT_RGBA`).
    """
    spec = mujoco.MjSpec()
    spec.modelname = "figure"
    spec.visual.global_.offwidth = width
    spec.visual.global_.offheight = height
    spec.visual.headlight.ambient = [0.42, 0.42, 0.42]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    spec.visual.headlight.specular = [0.08, 0.08, 0.08]
    spec.visual.quality.offsamples = 4
    sky = spec.add_texture()
    sky.name = "sky"
    sky.type = mujoco.mjtTexture.mjTEXTURE_SKYBOX
    sky.builtin = mujoco.mjtBuiltin.mjBUILTIN_FLAT
    sky.rgb1 = list(BACKGROUND)
    sky.rgb2 = list(BACKGROUND)
    sky.width = 16
    sky.height = 16

    mesh = obj.mesh
    vertices, faces, normals = surface.vertices, surface.faces, surface.normals
    for k, group in enumerate(groups):
        sub = faces[group.faces]
        used, inverse = np.unique(sub, return_inverse=True)
        name = _add_mesh(spec, f"bin{k}", vertices[used], inverse.reshape(-1, 3), normals[used])
        _add_visual_geom(spec, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, rgba=list(group.rgba))

    diag = float(np.linalg.norm(mesh.extents))
    p = np.asarray(obj.functional_point, dtype=np.float64)
    t = np.asarray(obj.function_direction, dtype=np.float64)
    r = 0.012 * diag
    _add_visual_geom(spec, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[r, 0, 0], pos=p.tolist(), rgba=list(MARK_RGBA))
    # t as an arrow pointing along t onto the functional point (from outside the part).
    length = 0.16 * diag
    head = 0.3 * length
    tip = p - 1.1 * r * t
    R = frame_from_z(t)
    _add_visual_geom(
        spec,
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[0.3 * r, (length - head) / 2, 0],
        pos=(tip - t * (head + (length - head) / 2)).tolist(),
        quat=_rotation_to_quat(R).tolist(),
        rgba=list(MARK_RGBA),
    )
    cone = trimesh.creation.cone(radius=0.8 * r, height=head, sections=24)
    cone_vertices = np.asarray(cone.vertices) @ R.T + tip - t * head
    name = _add_mesh(spec, "arrow_head", cone_vertices, np.asarray(cone.faces))
    _add_visual_geom(spec, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, rgba=list(MARK_RGBA))
    if marker_point is not None:
        _add_visual_geom(
            spec,
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.7 * r, 0, 0],
            pos=np.asarray(marker_point, dtype=np.float64).tolist(),
            rgba=list(POINT_RGBA),
        )

    for k, c in enumerate(contacts):
        push = np.asarray(c.push, dtype=np.float64)
        point = np.asarray(c.point, dtype=np.float64)
        _add_visual_geom(spec, name=f"contact{k}_dot", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.6 * r, 0, 0],
                         pos=point.tolist(), rgba=list(CONTACT_RGBA))
        stick = 0.6 * length  # long enough to show past the link that touches
        _add_visual_geom(
            spec, name=f"contact{k}_stick", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.25 * r, stick / 2, 0],
            pos=(point - push * stick / 2).tolist(), quat=_rotation_to_quat(frame_from_z(push)).tolist(),
            rgba=list(CONTACT_RGBA),
        )

    for k, geom in enumerate(hand_geoms):
        kwargs: dict[str, object] = {
            "pos": geom.T[:3, 3].tolist(),
            "quat": _rotation_to_quat(geom.T[:3, :3]).tolist(),
            "rgba": list(HAND_RGBA if hand_colors is None else hand_colors[k]),
        }
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            assert geom.vertices is not None and geom.faces is not None
            kwargs["meshname"] = _add_mesh(spec, f"hand{k}", geom.vertices, geom.faces)
        else:
            kwargs["size"] = geom.size.tolist()
        _add_visual_geom(spec, type=mujoco.mjtGeom(geom.type), **kwargs)

    for k, view in enumerate(views):
        cam = spec.worldbody.add_camera()
        cam.name = f"view{k}"
        cam.pos = view.position.tolist()
        cam.quat = _rotation_to_quat(view.R).tolist()
        cam.fovy = FOVY
    return spec.compile()


def ensure_egl() -> None:
    """Use MuJoCo's EGL context even when mujoco was imported before this module.

    ``import mujoco`` picks its GL backend from MUJOCO_GL once; when another module imported
    it first (without MUJOCO_GL), ``mujoco.Renderer`` would try GLFW, which needs a display.
    With :data:`GL_BACKEND` ``egl`` this swaps in the EGL context class for the process; an
    explicit other MUJOCO_GL (glfw, osmesa) is left alone.
    """
    if GL_BACKEND != "egl":
        return
    from mujoco.rendering.classic import gl_context

    current = getattr(gl_context, "GLContext", None)
    if current is None or not current.__module__.startswith("mujoco.egl"):
        platform = os.environ.get("PYOPENGL_PLATFORM")
        try:
            from mujoco.egl import GLContext
        except ImportError as exc:
            raise RuntimeError(
                f"offscreen rendering needs MuJoCo's EGL backend, which does not load ({exc}): "
                "install libegl1 and libegl-mesa0, and leave PYOPENGL_PLATFORM unset or 'egl'"
            ) from None
        finally:
            if platform is None:  # mujoco.egl sets it for PyOpenGL, already loaded by now
                os.environ.pop("PYOPENGL_PLATFORM", None)
        gl_context.GLContext = GLContext  # type: ignore[attr-defined]


def _render_views(
    model: mujoco.MjModel, n_views: int, width: int, height: int, segmentation: bool = False
) -> list[np.ndarray]:
    """RGB images (height, width, 3) uint8 of the model's cameras 0..n_views-1; with ``segmentation``
    MuJoCo's segmentation images instead, (height, width, 2) int32: object id and type per pixel (-1: none)."""
    ensure_egl()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    images = []
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        if segmentation:
            renderer.enable_segmentation_rendering()
        for k in range(n_views):
            renderer.update_scene(data, camera=k)
            images.append(renderer.render().copy())
    return images


def _overlay_contacts(
    images: list[np.ndarray], model: mujoco.MjModel, width: int, height: int
) -> list[np.ndarray]:
    """``images`` with the contact geoms of ``model`` (a scene without the hand, same cameras) painted on top.

    Contacts lie under the links that touch, so they are taken from the hand-less scene where the
    object alone hides them: a contact on the object's far side stays hidden, one under a finger shows.
    """
    ids = [g for g in range(model.ngeom) if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "")
           .startswith("contact")]
    colour = _render_views(model, len(images), width, height)
    segments = _render_views(model, len(images), width, height, segmentation=True)
    out = []
    for image, rgb, seg in zip(images, colour, segments, strict=True):
        mask = np.isin(seg[..., 0], ids) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
        image = image.copy()
        image[mask] = rgb[mask]
        out.append(image)
    return out


# ----------------------------------------------------------------------------------------------
# Text


def load_font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's default font at ``size`` pixels (the figures' and the rollout frames' text)."""
    try:
        return ImageFont.load_default(size=size)
    except (TypeError, OSError):  # Pillow without FreeType: the fixed bitmap font
        return ImageFont.load_default()


def _draw_legend(
    draw: ImageDraw.ImageDraw, title: str, width: int, band: int, region: bool, hand_note: str | None
) -> None:
    """Title line and colour legend in the top band (``width`` x ``band`` pixels), only what the figure shows."""
    size = max(10, band // 3)
    small = load_font(max(9, int(size * 0.85)))
    pad = max(4, size // 2)
    title_size = size
    font = load_font(title_size)
    while title_size > 8 and draw.textlength(title, font=font) > width - 2 * pad:  # narrow figures
        title_size -= 1
        font = load_font(title_size)
    draw.text((pad, pad // 2), title, fill=(0, 0, 0), font=font)
    y0 = pad // 2 + size + pad // 2
    h = max(6, size - 2)
    x = pad
    # Heatmap gradient bar.
    bar = 8 * h
    draw.text((x, y0), "heatmap 0", fill=(40, 40, 40), font=small)
    x += int(draw.textlength("heatmap 0", font=small)) + 4
    for i in range(bar):
        c = color_scale(np.array([i / (bar - 1)]), BLUE_LOW, BLUE_HIGH)[0]
        draw.line([(x + i, y0 + 1), (x + i, y0 + h)], fill=tuple(int(255 * v) for v in c))
    x += bar + 4
    draw.text((x, y0), "1", fill=(40, 40, 40), font=small)
    x += int(draw.textlength("1", font=small)) + 3 * pad

    def swatch(rgb: Sequence[float], text: str) -> None:
        nonlocal x
        draw.rectangle([x, y0 + 1, x + h, y0 + h], fill=tuple(int(255 * v) for v in rgb[:3]))
        x += h + 4
        draw.text((x, y0), text, fill=(40, 40, 40), font=small)
        x += int(draw.textlength(text, font=small)) + 3 * pad

    if region:
        swatch(RED_HIGH, "selected (refined) region")
    swatch(MARK_RGBA, "functional point, direction t")
    if hand_note:
        swatch((0.62, 0.62, 0.65), hand_note)


# ----------------------------------------------------------------------------------------------
# Figures


def render_heatmap(
    obj: ObjectModel,
    heatmap: Heatmap,
    path: str | Path,
    *,
    samples: ApproachSamples | None = None,
    reach: ReachMap | None = None,
    hand: HandModel | None = None,
    width: int = 1200,
    height: int = 600,
) -> Path:
    """Render the approach heatmap of ``obj`` as a PNG (the paper's Fig. 5, left column).

    Two opposite views side by side (the first leaning toward the functional part): the
    object coloured by the full heatmap (light grey-blue 0 to deep blue 1,
    :data:`HEATMAP_BINS` bins), the selected region (faces whose refined vertex score is
    > 0) in red by refined score (on the finely subdivided surface of :func:`display_surface`
    when ``samples`` are given, else on the mesh's own vertices), the functional point (green sphere) and the function
    direction t (green arrow), and a title/legend band at the top. With ``reach`` and
    ``hand``, the hand is drawn translucent grey at the best point (highest
    ``point_refined``; without a refined region, the best reachable point), its palm
    at ``reach.T_object_palm`` and the functional finger's chain at ``reach.finger_joints``;
    with ``samples`` that point is marked (dark grey sphere).

    Args:
        obj: the object; its mesh's vertices must match ``heatmap.vertex_score``.
        heatmap: the cluster stage's result.
        path: PNG file to write (its folder is created).
        samples: the sample stage's approach points (optional).
        reach: the reach stage's result (optional): reachable fraction and the best placement.
        hand: the hand of ``reach`` (needed to draw it).
        width, height: image size, pixels.

    Returns:
        The written path.

    Raises:
        ValueError: the heatmap's vertex arrays do not match the mesh, or the size is too small.
    """
    surface = display_surface(obj, heatmap, samples)
    if width < 200 or height < 150:
        raise ValueError(f"figure size {width}x{height}: expected at least 200x150 pixels")
    path = Path(path)
    band = max(30, height // 12)
    view_w, view_h = width // 2, height - band

    groups = heatmap_face_groups(surface.faces, surface.score, surface.refined)
    best = best_point(heatmap, reach)
    hand_geoms: list[PosedGeom] = []
    hand_note = None
    if reach is not None and hand is not None and best is not None:
        q = hand_joint_values(hand, reach, best)
        hand_geoms = posed_hand_geoms(hand, q, np.asarray(reach.T_object_palm[best]))
        refined = float(np.asarray(heatmap.point_refined)[best]) > 0
        hand_note = f"hand at {'best refined' if refined else 'best reachable'} point {best}"
    marker = None if samples is None or best is None else np.asarray(samples.points[best])

    points = [np.asarray(obj.mesh.vertices, dtype=np.float64)]
    for geom in hand_geoms:
        rad = geom.bounding_radius()
        points.append(geom.T[:3, 3] + np.concatenate([np.eye(3), -np.eye(3)]) * rad)
    points_all = np.concatenate(points)
    up, directions = view_axes(obj)
    views = [fit_view(points_all, d, up, view_w / view_h, label) for d, label in directions]

    model = _scene(obj, surface, groups, hand_geoms, marker, views, view_w, view_h)
    images = _render_views(model, len(views), view_w, view_h)

    canvas = Image.new("RGB", (width, height), tuple(int(255 * c) for c in BACKGROUND))
    draw = ImageDraw.Draw(canvas)
    label_font = load_font(max(9, band // 4))
    for k, (image, view) in enumerate(zip(images, views, strict=True)):
        canvas.paste(Image.fromarray(image), (k * view_w, band))
        draw.text((k * view_w + 6, height - band // 3 - 8), view.label, fill=(90, 90, 90), font=label_font)
    hand_name = reach.hand_name if reach is not None else heatmap.hand_name
    parts = [f"object {obj.name}", f"hand {hand_name}", f"finger {heatmap.finger}"]
    if reach is not None:
        n = len(reach.reachable)
        parts.append(f"reachable {100 * reach.reachable_fraction:.1f} % ({int(np.sum(reach.reachable))}/{n})")
    region = int(np.sum(heatmap.region))
    parts.append(f"selected cluster {heatmap.selected}: {region} points" if region else "no selected region")
    _draw_legend(draw, "   |   ".join(parts), width, band, any(g.refined for g in groups), hand_note)
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return path


# ----------------------------------------------------------------------------------------------
# The grasp figure (the paper's Fig. 5, right column)

#: The grasping hand (grey, mostly opaque) and its functional finger (orange).
GRASP_HAND_RGBA = (0.52, 0.52, 0.56, 0.72)
FUNCTIONAL_FINGER_RGBA = (0.96, 0.55, 0.08, 0.85)
#: Object colour when no heatmap is given.
PLAIN_RGBA = (*BLUE_LOW, 1.0)
#: Contacts of a grasp (:mod:`pipeline.contact_report`): a dot on the surface and its push as a short stick.
CONTACT_RGBA = (0.78, 0.05, 0.58, 1.0)


def finger_bodies(hand: HandModel, finger: str) -> set[int]:
    """MuJoCo body ids moved by the chain of ``finger``: the body of its first joint and all below it."""
    if finger not in hand.meta.fingers:
        raise ValueError(
            f"finger {finger!r} is not a finger of hand {hand.name!r}: expected one of {hand.finger_names}"
        )
    model = hand.mj_model
    joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, hand.meta.fingers[finger].joints[0])
    root = int(model.jnt_bodyid[joint])
    out = set()
    for b in range(model.nbody):
        a = b
        while a > 0 and a != root:
            a = int(model.body_parentid[a])
        if a == root:
            out.add(b)
    return out


def grasp_views(
    obj: ObjectModel,
    hand_geoms: Sequence[PosedGeom],
    functional: Sequence[bool],
    n_views: int,
    aspect: float,
) -> list[View]:
    """Cameras of the grasp figure: the functional side and the opposite side framing the object and
    the whole hand, and (third) a close-up of the functional finger on the functional part.

    Args:
        obj: the object.
        hand_geoms: the posed hand, object frame.
        functional: (len(hand_geoms),) which geoms belong to the functional finger.
        n_views: 1, 2 or 3.
        aspect: width / height of each view.

    The close-up looks across the function direction t (from the functional side, a little from
    behind the part) so the finger's contact with the part is seen nearly edge-on; it frames the
    functional finger and the object's surface within a quarter of the object's diagonal (at
    least 3 cm) of the functional point. Its up is -t for a part pressed into the object's large
    face (t along the thinnest bounding-box axis, e.g. a remote's button), else the figure's up.
    """
    if n_views not in (1, 2, 3):
        raise ValueError(f"n_views = {n_views}: expected 1, 2 or 3")
    up, directions = view_axes(obj)
    vertices = np.asarray(obj.mesh.vertices, dtype=np.float64)
    everything = np.concatenate([vertices, *[grasp_points_of(g) for g in hand_geoms]])
    views = [fit_view(everything, d, up, aspect, label) for d, label in directions[: min(n_views, 2)]]
    if n_views == 3:
        p = np.asarray(obj.functional_point, dtype=np.float64)
        t = np.asarray(obj.function_direction, dtype=np.float64)
        t = t / np.linalg.norm(t)
        # A part pressed into the object's large face (a button: t along the thin axis) is seen
        # from the side with -t up; otherwise the figure's up is kept.
        across = np.eye(3)[int(np.argmin(np.asarray(obj.mesh.extents)))]
        up3 = -t if abs(float(t @ across)) > 0.7 else up
        d = directions[0][0]
        side = d - (d @ t) * t
        side = d if np.linalg.norm(side) < 0.2 else side / np.linalg.norm(side)
        d3 = side + 0.35 * up3
        d3 = d3 / np.linalg.norm(d3)
        radius = max(0.25 * float(np.linalg.norm(obj.mesh.extents)), 0.03)
        near = vertices[np.linalg.norm(vertices - p, axis=1) < radius]
        finger = [grasp_points_of(g) for g, f in zip(hand_geoms, functional, strict=True) if f]
        points = np.concatenate([near, p[None], *finger])
        views.append(fit_view(points, d3, up3, aspect, "functional finger, close-up"))
    return views


def grasp_points_of(geom: PosedGeom) -> np.ndarray:
    """Six points (6, 3) bounding one posed geom (its centre +- its bounding radius along the axes)."""
    return geom.T[:3, 3] + np.concatenate([np.eye(3), -np.eye(3)]) * geom.bounding_radius()


def project(view: View, points: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel coordinates (n, 2) (column, row; origin top left) of ``points`` (n, 3) in ``view``.

    The pinhole model of the figures' cameras: vertical field of view :data:`FOVY`, image
    ``width`` x ``height`` pixels; points behind the camera get NaN.
    """
    rel = (np.asarray(points, dtype=np.float64) - view.position) @ view.R
    depth = -rel[:, 2]
    f = (height / 2) / math.tan(math.radians(FOVY) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = width / 2 + f * rel[:, 0] / depth
        v = height / 2 - f * rel[:, 1] / depth
    out = np.stack([u, v], axis=1)
    out[depth <= 0] = np.nan
    return out


def grasp_caption(
    obj: ObjectModel, hand: HandModel, grasps: Grasps, index: int, sim: SimResults | None = None
) -> list[str]:
    """The grasp figure's caption lines: what was planned, the grasp's energies and metrics, its verdict.

    Energies are GraspIt's mm equivalents (:mod:`stages.grasp_energy`); the functional distance is in
    mm and the pad angle to t in degrees; epsilon is the Ferrari-Canny metric (all contacts, and the
    holding contacts without the functional finger).
    """
    i = int(index)
    w = grasps.weights
    weights = "/".join(f"{float(w[k]):.2f}" for k in ("alpha", "beta", "gamma") if k in w)
    n_ok = int(np.asarray(grasps.attempt_success).sum())
    title = (
        f"object {obj.name}   |   hand {hand.name}   |   functional finger {grasps.finger}   |   "
        f"grasp {i} (attempt {int(grasps.attempt[i])}, rank {int(grasps.rank[i])})"
    )
    metrics = (
        f"E {grasps.energy[i]:.2f} = {weights} x (contact {grasps.energy_contact[i]:.2f}, functional "
        f"{grasps.energy_functional[i]:.2f}, palm {grasps.energy_palm[i]:.2f})   |   functional pad "
        f"{1000 * grasps.functional_distance[i]:.1f} mm / {math.degrees(grasps.functional_angle[i]):.0f} deg "
        f"from the part   |   penetration {1000 * max(0.0, float(grasps.penetration[i])):.1f} mm   |   "
        f"{int(grasps.contact_count[i])} links touching   |   epsilon {format_epsilon(grasps.epsilon[i])} "
        f"(holding {format_epsilon(grasps.epsilon_holding[i])})"
    )
    if bool(grasps.success[i]):
        verdict = "FUNCTIONAL GRASP (pad on the part facing t, penetration within limit, force closure)"
    else:
        verdict = f"NOT a functional grasp: {'; '.join(grasps.failure_reasons(i))}"
    verdict += f"   |   functional grasp in {n_ok}/{grasps.attempts} attempt(s)"
    if sim is not None and i < len(sim.passed):
        if bool(sim.rejected[i]):
            verdict += "   |   simulation: rejected (initial penetration)"
        else:
            steps = ", ".join(
                f"{name} {'ok' if bool(getattr(sim, f'{name}_ok')[i]) else 'failed'}"
                for name in ("lift", "press", "disturb")
            )
            verdict += f"   |   simulation: {'passed' if bool(sim.passed[i]) else 'failed'} ({steps})"
    return [title, metrics, verdict]


def _draw_grasp_legend(
    draw: ImageDraw.ImageDraw, lines: Sequence[str], width: int, band: int, heatmap: bool, region: bool,
    contacts: bool = False,
) -> None:
    """Caption lines and the colour legend in the top band (``width`` x ``band`` pixels)."""
    rows = len(lines) + 1
    size = max(9, int(band / (rows * 1.45)))
    pad = max(4, size // 2)
    y = pad // 2
    for k, line in enumerate(lines):
        s = size if k == 0 else max(8, int(size * 0.9))
        font = load_font(s)
        while s > 7 and draw.textlength(line, font=font) > width - 2 * pad:  # narrow figures
            s -= 1
            font = load_font(s)
        draw.text((pad, y), line, fill=(0, 0, 0) if k != len(lines) - 1 else (20, 20, 120), font=font)
        y += int(size * 1.35)
    small = load_font(max(8, int(size * 0.85)))
    h = max(6, size - 2)
    x = pad
    if heatmap:
        bar = 8 * h
        draw.text((x, y), "heatmap 0", fill=(40, 40, 40), font=small)
        x += int(draw.textlength("heatmap 0", font=small)) + 4
        for i in range(bar):
            c = color_scale(np.array([i / (bar - 1)]), BLUE_LOW, BLUE_HIGH)[0]
            draw.line([(x + i, y + 1), (x + i, y + h)], fill=tuple(int(255 * v) for v in c))
        x += bar + 4
        draw.text((x, y), "1", fill=(40, 40, 40), font=small)
        x += int(draw.textlength("1", font=small)) + 3 * pad
    swatches = [(RED_HIGH, "selected (refined) region")] if region else []
    swatches += [
        (MARK_RGBA, "functional point, direction t"),
        ((0.66, 0.66, 0.69), "hand"),
        (FUNCTIONAL_FINGER_RGBA, "functional finger"),
    ]
    if contacts:
        swatches.append((CONTACT_RGBA, "contacts, push direction"))
    for rgb, text in swatches:
        draw.rectangle([x, y + 1, x + h, y + h], fill=tuple(int(255 * v) for v in rgb[:3]))
        x += h + 4
        draw.text((x, y), text, fill=(40, 40, 40), font=small)
        x += int(draw.textlength(text, font=small)) + 3 * pad


def render_grasp(
    obj: ObjectModel,
    hand: HandModel,
    grasps: Grasps,
    path: str | Path,
    *,
    heatmap: Heatmap | None = None,
    samples: ApproachSamples | None = None,
    index: int | None = None,
    sim: SimResults | None = None,
    contacts: Sequence[GraspContact] | None = None,
    n_views: int = 3,
    show_hand: bool = True,
    width: int = 1350,
    height: int = 560,
) -> Path:
    """Render one planned grasp on the object as a PNG (the paper's Fig. 5, right column).

    The object coloured by the heatmap (as :func:`render_heatmap`: full heatmap blue, selected
    region red; without ``heatmap`` plain light blue), the functional point and direction t
    (green), and the hand posed at the grasp (palm body at ``grasps.T_object_palm[index]``,
    joints ``grasps.joints[index]``; grey, the functional finger orange), from ``n_views``
    views side by side: the functional side, the opposite side, and a close-up of the
    functional finger on the part (:func:`grasp_views`). A band at the top holds the caption
    (:func:`grasp_caption`: object, hand, energies, functional distance and angle, epsilon,
    the functional-grasp verdict and, with ``sim``, the simulation verdict) and the legend.

    Args:
        obj: the object planned on (its mesh's vertices must match the heatmap's vertex arrays).
        hand: the hand of ``grasps``.
        grasps: the plan stage's result.
        path: PNG file to write (its folder is created).
        heatmap: the cluster stage's result the plan used (optional).
        samples: the approach points of ``heatmap``: with them the heatmap is drawn on the finely
            subdivided surface (:func:`display_surface`), without on the mesh's own vertices.
        index: grasp row to draw; default :meth:`Grasps.best_index` (the lowest-energy
            functional grasp, else the lowest-energy grasp).
        sim: the simulate stage's result over the same grasps (optional), for the caption.
        contacts: the contacts of grasp ``index`` (:func:`pipeline.contact_report.grasp_contacts`), drawn
            as dots with sticks along their pushes (optional; with ``show_hand`` only).
        n_views: 1, 2 or 3 views.
        show_hand: False draws the same views without the hand (for comparisons).
        width, height: image size, pixels.

    Returns:
        The written path.

    Raises:
        ValueError: no grasps, an index out of range, grasps of another object or hand, a
            heatmap that does not match the mesh, or a size too small.
    """
    n = len(np.asarray(grasps.energy))
    if n == 0:
        raise ValueError("grasps is empty: nothing to draw")
    if grasps.hand_name != hand.name:
        raise ValueError(f"grasps are of hand {grasps.hand_name!r}, not {hand.name!r}")
    if grasps.object_name != obj.name:
        raise ValueError(f"grasps are of object {grasps.object_name!r}, not {obj.name!r}")
    i = grasps.best_index() if index is None else int(index)
    if not 0 <= i < n:
        raise ValueError(f"grasp index {index}: expected 0..{n - 1}")
    surface = display_surface(obj, heatmap, samples)
    if width < 300 or height < 200:
        raise ValueError(f"figure size {width}x{height}: expected at least 300x200 pixels")
    if n_views not in (1, 2, 3):
        raise ValueError(f"n_views = {n_views}: expected 1, 2 or 3")
    path = Path(path)
    band = max(56, height // 6)
    view_w, view_h = width // n_views, height - band

    if heatmap is None:
        groups = [FaceGroup(np.arange(len(surface.faces)), PLAIN_RGBA)]
    else:
        groups = heatmap_face_groups(surface.faces, surface.score, surface.refined)
    q = grasp_joint_values(hand, grasps, i)
    geoms = posed_hand_geoms(hand, q, np.asarray(grasps.T_object_palm[i], dtype=np.float64))
    bodies = finger_bodies(hand, grasps.finger)
    functional = [g.body in bodies for g in geoms]
    views = grasp_views(obj, geoms, functional, n_views, view_w / view_h)
    colors = [FUNCTIONAL_FINGER_RGBA if f else GRASP_HAND_RGBA for f in functional]
    shown = geoms if show_hand else []
    model = _scene(obj, surface, groups, shown, None, views, view_w, view_h, hand_colors=colors if show_hand else None)
    images = _render_views(model, len(views), view_w, view_h)
    marks = list(contacts or []) if show_hand else []
    if marks:
        bare = _scene(obj, surface, groups, [], None, views, view_w, view_h, contacts=marks)
        images = _overlay_contacts(images, bare, view_w, view_h)

    canvas = Image.new("RGB", (width, height), tuple(int(255 * c) for c in BACKGROUND))
    draw = ImageDraw.Draw(canvas)
    label_font = load_font(max(9, band // 5))
    for k, (image, view) in enumerate(zip(images, views, strict=True)):
        canvas.paste(Image.fromarray(image), (k * view_w, band))
        xy = (k * view_w + 6, height - band // 4 - 8)
        draw.rectangle(draw.textbbox(xy, view.label, font=label_font), fill=(255, 255, 255))
        draw.text(xy, view.label, fill=(90, 90, 90), font=label_font)
        if k:
            draw.line([(k * view_w, band), (k * view_w, height)], fill=(215, 215, 215))
    _draw_grasp_legend(
        draw, grasp_caption(obj, hand, grasps, i, sim), width, band, heatmap is not None,
        any(g.refined for g in groups), bool(marks),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    canvas.save(path)
    return path
