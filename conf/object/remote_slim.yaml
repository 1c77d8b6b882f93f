# Slim TV remote (family `remote`, design slim); the thumb presses the main button.
name: remote_slim
mesh:
  source: generated
  family: remote
  params:                     # null = the family's default (stages/object_families.py), metres
    design: slim
    length: null
    width: null
    thickness: null
    button_radius: null
    button_height: null
functional_part: null
function_direction: null
functional_point: null
functional_finger: null
mass: 0.12                    # kg
friction: 0.7
