# Tall trigger spray bottle (family `trigger_spray`, design tall); index finger on the trigger.
name: spray
mesh:
  source: generated
  family: trigger_spray
  params: {design: tall}
functional_part: null
function_direction: null
functional_point: null
functional_finger: null
mass: 0.361                   # kg (paper, Table II, object a)
friction: 0.6
