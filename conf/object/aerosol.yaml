# Aerosol (nozzle) spray can (family `aerosol`); index finger on the top button.
name: aerosol
mesh:
  source: generated
  family: aerosol
  params: {}
functional_part: null
function_direction: null      # null: press straight down (-z)
functional_point: null
functional_finger: null
mass: 0.243                   # kg (paper, Table II, object c)
friction: 0.5
