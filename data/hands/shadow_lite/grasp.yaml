# Grasp metadata of the Shadow Hand Lite (see README.md for sources).
# Lengths in metres, angles in radians, vectors in the named body's frame.
name: shadow_lite
model: shadow_lite.xml

palm:
  body: palm
  point: [0.004, -0.0085, 0.05]   # centre of the palmar face
  approach: [0.0, -1.0, 0.0]      # outward palm normal: the hand moves along it onto an object
  standoff: 0.002                 # gap kept between palm face and object in placements

fingers:                          # chains from the palm to the fingertip pad
  ff: {joints: [FFJ4, FFJ3, FFJ2, FFJ1], pad: {body: ffdistal, point: [0.0, -0.009, 0.014], normal: [0.0, -1.0, 0.0], span: [-0.008, 0.003]}}
  mf: {joints: [MFJ4, MFJ3, MFJ2, MFJ1], pad: {body: mfdistal, point: [0.0, -0.009, 0.014], normal: [0.0, -1.0, 0.0], span: [-0.008, 0.003]}}
  rf: {joints: [RFJ4, RFJ3, RFJ2, RFJ1], pad: {body: rfdistal, point: [0.0, -0.009, 0.014], normal: [0.0, -1.0, 0.0], span: [-0.008, 0.003]}}
  th: {joints: [THJ5, THJ4, THJ2, THJ1], pad: {body: thdistal, point: [-0.009, 0.0, 0.018], normal: [-1.0, 0.0, 0.0], span: [-0.012, 0.003]}}

# Actuated DOF -> joints: q_joint = offset + sum_dof coef * a_dof. J1 and J2 of
# each finger share one actuator (J0 = J1 + J2); the kinematic model splits it 1:1.
dofs:
  FFJ4: {FFJ4: 1.0}
  FFJ3: {FFJ3: 1.0}
  FFJ0: {FFJ2: 0.5, FFJ1: 0.5}
  MFJ4: {MFJ4: 1.0}
  MFJ3: {MFJ3: 1.0}
  MFJ0: {MFJ2: 0.5, MFJ1: 0.5}
  RFJ4: {RFJ4: 1.0}
  RFJ3: {RFJ3: 1.0}
  RFJ0: {RFJ2: 0.5, RFJ1: 0.5}
  THJ5: {THJ5: 1.0}
  THJ4: {THJ4: 1.0}
  THJ2: {THJ2: 1.0}
  THJ1: {THJ1: 1.0}

# Postural synergies over the 13 DOF (dof = origin + sum_k a_k e_k, each e_k
# normalised to unit length by the loader). Derivation: README.md.
eigengrasps:
  origin: {FFJ3: 0.3, FFJ0: 0.4, MFJ3: 0.3, MFJ0: 0.4, RFJ3: 0.3, RFJ0: 0.4, THJ5: 0.3, THJ4: 0.6, THJ1: 0.2}
  basis:
    flexion:    {FFJ3: 1.0, FFJ0: 1.4, MFJ3: 1.0, MFJ0: 1.4, RFJ3: 1.0, RFJ0: 1.4, THJ1: 0.6, THJ2: 0.3}
    opposition: {THJ5: 1.0, THJ4: 0.8, THJ2: 0.3, THJ1: 0.4, FFJ3: 0.2, MFJ3: 0.15, RFJ3: 0.1}
    spread:     {FFJ4: 1.0, MFJ4: 0.3, RFJ4: 1.0}

# Virtual contacts, derived from each listed body's collision geoms: `count`
# points spread over the geom's side facing `normal` (body frame), GraspIt-style
# (4 on the palm, 3 per finger, 2 on the thumb plus its pad).
contacts:
  palm:       {normal: [0.0, -1.0, 0.0], count: 4, geoms: [palm_main]}
  ffproximal: {normal: [0.0, -1.0, 0.0], count: 1}
  ffmiddle:   {normal: [0.0, -1.0, 0.0], count: 1}
  ffdistal:   {normal: [0.0, -1.0, 0.0], count: 1}
  mfproximal: {normal: [0.0, -1.0, 0.0], count: 1}
  mfmiddle:   {normal: [0.0, -1.0, 0.0], count: 1}
  mfdistal:   {normal: [0.0, -1.0, 0.0], count: 1}
  rfproximal: {normal: [0.0, -1.0, 0.0], count: 1}
  rfmiddle:   {normal: [0.0, -1.0, 0.0], count: 1}
  rfdistal:   {normal: [0.0, -1.0, 0.0], count: 1}
  thmiddle:   {normal: [-1.0, 0.0, 0.0], count: 1}
  thdistal:   {normal: [-1.0, 0.0, 0.0], count: 1}

functional:
  fingers: [ff, mf, th]           # fingers that may be functional
  roles: {index: ff, thumb: th}   # object specs name a role; this maps it to a finger

energy_weights: {alpha: 0.75, beta: 0.2, gamma: 0.05}   # the paper's Shadow Hand Lite weights

# Holding fingers whose own DOF the planner searches beside the synergies (plan.free_fingers: null
# reads this): the thumb, whose synergy postures push from behind the drill's grip or from the
# fingers' side, rarely across from them (README "Freeing the thumb").
free_fingers: [th]
