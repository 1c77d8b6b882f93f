# Small trigger spray bottle (family `trigger_spray`, design small); index finger on the trigger.
name: spray_small
mesh:
  source: generated
  family: trigger_spray
  params:                     # null = the family's default (stages/object_families.py), metres
    design: small
    body_height: null
    body_depth: null
    body_width: null
    neck_radius: null
    neck_height: null
    head_length: null
    head_height: null
    head_width: null
    nozzle_length: null
    trigger_width: null
    trigger_height: null
    trigger_depth: null
functional_part: null
function_direction: null
functional_point: null
functional_finger: null
mass: 0.133                   # kg (paper, Table II, object b)
friction: 0.6
