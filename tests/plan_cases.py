"""The plan stage's test cases shared by its test modules: a box with a button and the default planner.

The box's fixtures (``box_case``, ``box_planned``) are in conftest.py, made once per session.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import trimesh
from conftest import hand_of

from stages import cluster, reach, sample
from stages.object_model import load_object
from stages.plan import PlanParams

#: The button on the box's top face: the functional part, metres.
BUTTON = {"box": {"center": [0.0, 0.0, 0.07], "half_extents": [0.008, 0.008, 0.003]}}


def box_spec(mesh: Path) -> dict[str, Any]:
    """The object spec of the box mesh at ``mesh``: the index presses the button down."""
    return {
        "name": "button_box",
        "mesh": {"source": "file", "path": str(mesh), "scale": 1.0},
        "functional_part": BUTTON,
        "function_direction": [0.0, 0.0, -1.0],
        "functional_point": [0.0, 0.0, 0.07],
        "functional_finger": "index",
        "mass": 0.3,
        "friction": 0.6,
    }


def make_box_case(path: Path) -> dict[str, Any]:
    """The 4.5 x 4.5 x 14 cm box written to ``path`` and its sample, reach and cluster results with the Shadow hand."""
    box = trimesh.creation.box([0.045, 0.045, 0.14])
    v, f = trimesh.remesh.subdivide_to_size(box.vertices, box.faces, max_edge=0.006)
    trimesh.Trimesh(v, f).export(path)
    obj = load_object(box_spec(path))
    hand = hand_of("shadow")
    samples = sample.run(sample.SampleParams(points=400, surface_samples=12000, sdf_spacing=0.0025), obj, seed=0)
    finger = reach.resolve_functional_finger(hand, obj)
    reach_map = reach.run(reach.ReachParams(trials=48), samples, obj, hand, finger, seed=0)
    heatmap = cluster.run(cluster.ClusterParams(), reach_map, samples, obj)
    return {"path": path, "obj": obj, "hand": hand, "samples": samples, "finger": finger, "reach": reach_map,
            "heatmap": heatmap}


#: The default planner, 5 attempts.
BOX_PLAN = PlanParams(attempts=5)
