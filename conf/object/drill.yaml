# Pistol-grip power drill (parametric family `drill`); index finger on the trigger.
name: drill
mesh:
  source: generated
  family: drill
  params: {}                  # size parameters, metres (stages/object_families.py)
functional_part: null         # null: the generator's trigger region
function_direction: null      # null: the generator's pull direction (toward the grip)
functional_point: null        # null: the generator's meeting point on the trigger face
functional_finger: null       # null: the generator's role (index)
mass: 1.033                   # kg (paper, Table II, object d)
friction: 0.8
