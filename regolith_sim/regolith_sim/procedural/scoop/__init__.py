"""Parametric excavation scoop: 49 parameters, a seeded distribution, validation and the mesh.

Frames
------
The tool lives in the Franka flange frame (panda_link8): origin at the flange center, +z along the
mounting axis away from the flange (down while the arm digs with the flange facing down). The mount
plate (a disc of `mount_radius`, `mount_plate_thickness` thick) spans z in [0, plate]; the scoop body
hangs below it at larger z. The scoop's mouth opens toward +x (tilted by `mount_angle` about +y and
by `mouth_tilt`), the cutting edge is the rim of the wall farthest from the flange.

The body is built in a construction frame B: z_B is the mouth axis (0 at the closed base, `depth` at
the rim), x_B runs from the back wall (flange side, negative) to the front wall (cutting-edge side,
positive), y_B across the width. B maps to the flange frame by (x, y, z)_f = (z_B, -y_B, x_B) up to
the mount offsets: so the "front" wall is the floor of the scoop while digging, the "back" wall its
roof, where the mount attaches.

Shape
-----
Each cross-section of the body at depth z is a rounded quadrilateral (a Minkowski sum of a core
quad and a disc), so walls have exactly the wall thickness and the inner and outer surfaces are
sampled at the same outward normals. The walls follow profiles of the depth, as in the reference
pipeline: wall displacement = linear * half_size * g(u, exponent) + offset, with u the distance
from the rim as a fraction of the depth (0 at the rim, 1 at the base) and g a smoothed u**exponent.
The base is joined to the walls by a fillet. Lip, teeth, mount and wear are added with manifold3d
booleans on convex pieces, so every tool is a closed, consistently oriented 2-manifold.

Mount: a hull from the flange plate to a neck through the back wall; the body's point closest to the
flange sits `mount_standoff` below the plate, the neck's center `mount_offset_x` from the middle of
the back wall, the body pitched by `mount_angle` about +y. Wear: a chamfer along the outer corner of
the cutting edge (`edge_blunting`), teeth snapped off at a slant or gone (`tooth_*_fraction`, drawn
per tooth from `wear_seed`), an irregular chunk broken out of the rim (`material_loss`), and a
thinner front wall (`floor_abrasion`); fragments that no longer hang on the flange are dropped.

Reference mapping (excavation-task.md, 40 draws): sizes, mouth opening, creases, the 3 x 3 wall
profile terms, side direction, wall thickness, lip (25 %) and teeth (10 %) draws and the mount
offsets keep their reference distributions (the linear profile terms are scaled 2.5x because they
are normalized here); the reference's base-vertex counts, tooth "validity" and tooth creases are
tessellation details of its Blender pipeline with no counterpart; tilt, plan taper, base thickness,
lip shape, tooth shape details, neck and all wear parameters are additions.

Modules: params (ScoopParams, ranges, seeds), layout (the geometry before booleans, validate),
sampling (the training distribution), build (the mesh: Tool, generate_tool, tool_from_seed).
"""

from regolith_sim.procedural.scoop.build import Tool, generate_tool, tool_from_seed
from regolith_sim.procedural.scoop.layout import validate
from regolith_sim.procedural.scoop.params import (
                                                  DEFAULT_DENSITY,
                                                  HELDOUT_SEED_START,
                                                  MAX_SEED,
                                                  PARAMETER_NAMES,
                                                  PARAMETER_RANGES,
                                                  TRAINING_SEEDS,
                                                  ScoopParams,
                                                  is_training_seed,
)
from regolith_sim.procedural.scoop.sampling import (
                                                  SAMPLING_BOUNDS,
                                                  SAMPLING_DISTRIBUTION,
                                                  outside_training_support,
                                                  sample_tool_params,
)

__all__ = [
    "DEFAULT_DENSITY", "HELDOUT_SEED_START", "MAX_SEED", "PARAMETER_NAMES", "PARAMETER_RANGES", "SAMPLING_BOUNDS",
    "SAMPLING_DISTRIBUTION", "TRAINING_SEEDS", "ScoopParams", "Tool", "generate_tool", "is_training_seed",
    "outside_training_support", "sample_tool_params", "tool_from_seed", "validate",
]
