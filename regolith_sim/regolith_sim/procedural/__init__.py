"""Procedural excavation tools and lunar terrains (ROS-free core).

Tools: `sample_tool_params(rng)`, `generate_tool(params)`, `tool_from_seed(seed)`, the held-out set
`heldout_tools()`, the specialist's `specialist_tool()` and `tool_by_name(spec)` for the
ResetEpisode `tool` string. Terrains: `sample_terrain(rng)`, `terrain_from_seed(seed)`,
`flat_terrain()`. Files and pictures: `regolith_sim.procedural.export`.
"""

from regolith_sim.procedural.heldout import (
                                             HELDOUT_NAMES,
                                             HELDOUT_PROCEDURAL_SEEDS,
                                             MANUAL_DESIGNS,
                                             SPECIALIST_NAME,
                                             heldout_tools,
                                             specialist_tool,
                                             tool_by_name,
)
from regolith_sim.procedural.mesh import MassProperties, SignedDistanceGrid, mass_properties
from regolith_sim.procedural.scoop import (
                                             DEFAULT_DENSITY,
                                             HELDOUT_SEED_START,
                                             PARAMETER_NAMES,
                                             PARAMETER_RANGES,
                                             SAMPLING_DISTRIBUTION,
                                             TRAINING_SEEDS,
                                             ScoopParams,
                                             Tool,
                                             generate_tool,
                                             is_training_seed,
                                             sample_tool_params,
                                             tool_from_seed,
                                             validate,
)
from regolith_sim.procedural.terrain import (
                                             MujocoHeightField,
                                             Terrain,
                                             TerrainParams,
                                             flat_terrain,
                                             generate_terrain,
                                             sample_terrain,
                                             terrain_from_seed,
)

__all__ = [
    "DEFAULT_DENSITY", "HELDOUT_NAMES", "HELDOUT_PROCEDURAL_SEEDS", "HELDOUT_SEED_START", "MANUAL_DESIGNS",
    "MassProperties", "MujocoHeightField", "PARAMETER_NAMES", "PARAMETER_RANGES", "SAMPLING_DISTRIBUTION",
    "SPECIALIST_NAME", "ScoopParams", "SignedDistanceGrid", "TRAINING_SEEDS", "Terrain", "TerrainParams",
    "Tool", "flat_terrain", "generate_terrain", "generate_tool", "heldout_tools", "is_training_seed",
    "mass_properties", "sample_terrain", "sample_tool_params", "specialist_tool", "terrain_from_seed",
    "tool_by_name", "tool_from_seed", "validate",
]
