# Aerosol (nozzle) spray can (family `aerosol`); index finger on the top button.
name: aerosol
mesh:
  source: generated
  family: aerosol
  params:                     # null = the family's default (stages/object_families.py), metres
    body_radius: null
    body_height: null
    shoulder_height: null
    cup_radius: null
    cup_height: null
    button_radius: null
    button_height: null
functional_part: null
function_direction: null      # null: press straight down (-z)
functional_point: null
functional_finger: null
mass: 0.243                   # kg (paper, Table II, object c)
friction: 0.5
