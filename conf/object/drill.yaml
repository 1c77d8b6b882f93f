# Pistol-grip power drill (parametric family `drill`); index finger on the trigger.
name: drill
mesh:
  source: generated
  family: drill
  params:                     # null = the family's default (stages/object_families.py), metres
    body_length: null
    body_radius: null
    chuck_length: null
    chuck_radius: null
    bit_length: null
    grip_length: null
    grip_width: null
    grip_depth: null
    trigger_width: null
    trigger_height: null
    trigger_depth: null
    battery_length: null
    battery_width: null
    battery_height: null
functional_part: null         # null: the generator's trigger region
function_direction: null      # null: the generator's pull direction (toward the grip)
functional_point: null        # null: the generator's meeting point on the trigger face
functional_finger: null       # null: the generator's role (index)
mass: 1.033                   # kg (paper, Table II, object d)
friction: 0.8
