# Flat TV remote (family `remote`, design flat); the thumb presses the main button.
name: remote
mesh:
  source: generated
  family: remote
  params:                     # null = the family's default (stages/object_families.py), metres
    design: flat
    length: null
    width: null
    thickness: null
    button_radius: null
    button_height: null
functional_part: null
function_direction: null
functional_point: null
functional_finger: null       # null: the generator's role (thumb)
mass: 0.148                   # kg (paper, Table II, object e)
friction: 0.7
