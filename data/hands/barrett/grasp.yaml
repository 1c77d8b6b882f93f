# Grasp metadata of the Barrett BH-280 (see README.md for sources).
# Lengths in metres, angles in radians, vectors in the named body's frame.
name: barrett
model: barrett.xml

palm:
  body: palm
  point: [0.0, 0.0, 0.0]          # centre of the palm face
  approach: [0.0, 0.0, 1.0]       # outward palm normal: the hand moves along it onto an object
  standoff: 0.002

fingers:
  f1: {joints: [f1_spread, f1_inner, f1_outer], pad: {body: f1_outer, point: [0.0, -0.0105, 0.04], normal: [0.0, -1.0, 0.0], span: [-0.03, 0.005]}}
  f2: {joints: [f2_spread, f2_inner, f2_outer], pad: {body: f2_outer, point: [0.0, -0.0105, 0.04], normal: [0.0, -1.0, 0.0], span: [-0.03, 0.005]}}
  f3: {joints: [f3_inner, f3_outer], pad: {body: f3_outer, point: [0.0, -0.0105, 0.04], normal: [0.0, -1.0, 0.0], span: [-0.03, 0.005]}}

# 4 actuated DOF: one spread angle shared by F1 and F2, one flexion per finger
# driving inner and outer joints with outer = inner / 3. Flexion 0 is the open,
# flat finger (inner link along the palm plane), as on the real hand and in GraspIt.
dofs:
  spread: {f1_spread: 1.0, f2_spread: 1.0}
  f1: {f1_inner: 1.0, f1_outer: 0.333333}
  f2: {f2_inner: 1.0, f2_outer: 0.333333}
  f3: {f3_inner: 1.0, f3_outer: 0.333333}

# GraspIt's two Barrett eigengrasps and origin (REFERENCE.md section 3).
eigengrasps:
  origin: {spread: 1.13, f1: 0.79, f2: 0.79, f3: 0.79}
  basis:
    spread: {spread: 1.0}
    flexion: {f1: 1.0, f2: 1.0, f3: 1.0}

# Virtual contacts: GraspIt's Barrett layout (4 palm, per finger 2 on the
# inner and 2 on the outer link) derived from the collision geoms, plus the pads.
contacts:
  palm:     {normal: [0.0, 0.0, 1.0], count: 4, geoms: [palm_body]}
  f1_inner: {normal: [0.0, -1.0, 0.0], count: 2}
  f1_outer: {normal: [0.0, -1.0, 0.0], count: 2}
  f2_inner: {normal: [0.0, -1.0, 0.0], count: 2}
  f2_outer: {normal: [0.0, -1.0, 0.0], count: 2}
  f3_inner: {normal: [0.0, -1.0, 0.0], count: 2}
  f3_outer: {normal: [0.0, -1.0, 0.0], count: 2}

# The paper uses one of the coupled fingers as the Barrett's functional finger for
# every object ("one of the coupled fingers is chosen"), the thumb-role remote
# included: the hand has no thumb, and F3, without a spread joint, reaches no
# remote button (README.md).
functional:
  fingers: [f1, f2]
  roles: {index: f1, thumb: f1}

energy_weights: {alpha: 0.6, beta: 0.35, gamma: 0.05}   # the paper's Barrett weights
