# Flat TV remote (family `remote`, design flat); the thumb presses the main button.
name: remote
mesh:
  source: generated
  family: remote
  params: {design: flat}
functional_part: null
function_direction: null
functional_point: null
functional_finger: null       # null: the generator's role (thumb)
mass: 0.148                   # kg (paper, Table II, object e)
friction: 0.7
