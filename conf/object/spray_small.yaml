# Small trigger spray bottle (family `trigger_spray`, design small); index finger on the trigger.
name: spray_small
mesh:
  source: generated
  family: trigger_spray
  params: {design: small}
functional_part: null
function_direction: null
functional_point: null
functional_finger: null
mass: 0.133                   # kg (paper, Table II, object b)
friction: 0.6
