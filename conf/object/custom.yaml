# A user mesh with a functional-part spec. Set the ??? values, e.g.
#   python -m pipeline +object=custom object.mesh.path=/abs/tool.stl \
#     'object.functional_part={box:{center:[0,0,0.1],half_extents:[0.01,0.01,0.01]}}' \
#     'object.function_direction=[0,0,-1]' 'object.functional_point=[0,0,0.11]' +hand=shadow
# or copy this file into your own config folder (hydra.searchpath).
name: custom
mesh:
  source: file
  path: ???                   # OBJ / STL / PLY / GLB, metres (or set scale)
  scale: 1.0
  max_edge: 0.005             # m: longer edges are split (CAD exports have faces as large as the tool's sides; the
                              # functional part is the faces whose centres lie in its region); null keeps the faces
functional_part: ???          # {box: {center, half_extents}} | {sphere: {center, radius}} | {faces: [ids]}
function_direction: ???       # unit vector the part is pulled / pressed along
functional_point: ???         # where the fingertip pad meets the part, on its surface
functional_finger: index      # a role (index, thumb) or a finger name of the hand
mass: 0.3                     # kg
friction: 0.6
