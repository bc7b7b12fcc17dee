"""The scoop's 49 parameters (ScoopParams), their valid ranges and value checks, the seed ranges and the
default density. Pure data: no geometry."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class ScoopParams:
    """Every parameter of one scoop (lengths in m, angles in rad). The defaults are a plain scoop
    at the center of the distribution (the specialist's tool). Lip and teeth parameters only act
    when `has_lip` / `has_teeth` are set, wear parameters only when nonzero."""

    # Overall size and mouth.
    height: float = 0.125  # body extent along the mount axis: back wall to front wall
    width: float = 0.15  # across the mouth (y)
    depth: float = 0.15  # along the mouth axis: closed base to rim
    mouth_opening: float = 1.0  # rim size / base size (a flare of all walls)
    mouth_tilt: float = 0.0  # rim plane cut back over the back wall, hinged at the cutting edge
    # Rounding (reference: subdivision creases; 0 = fully rounded, 1 = sharp).
    edge_crease: float = 0.05  # wall-to-wall edges
    vertex_crease: float = 0.025  # base-to-wall fillet
    # Wall profiles over the depth: linear term (fraction of the half size), exponent, offset (m).
    front_linear: float = 0.0
    front_exponent: float = 0.6
    front_offset: float = 0.0
    back_linear: float = 0.0
    back_exponent: float = 0.5
    back_offset: float = 0.0
    side_linear: float = 0.0
    side_exponent: float = 0.5
    side_offset: float = 0.0  # lateral shift (+y of the flange) of the body against the mount
    side_direction: int = 1  # sign of the plan taper: +1 widens the body toward the cutting edge
    plan_taper: float = 0.0  # relative width difference between the cutting-edge and the back side
    # Walls.
    wall_thickness: float = 0.004
    base_thickness_ratio: float = 1.0  # closed base thickness / wall thickness
    # Lip: a plate continuing the cutting edge beyond the rim.
    has_lip: bool = False
    lip_length: float = 0.02
    lip_angle: float = -0.25  # negative bends it outward (away from the cavity)
    lip_width: float = 0.6  # fraction of the cutting-edge length it covers
    lip_taper: float = 1.0  # tip width / base width
    lip_tip_thickness: float = 1.0  # tip thickness / wall thickness (< 1 sharpens it)
    # Teeth along the cutting edge (on the lip's tip when there is a lip).
    has_teeth: bool = False
    tooth_count: int = 11
    tooth_length: float = 0.018  # beyond the edge
    tooth_width: float = 0.008  # at the base, along the edge
    tooth_thickness: float = 0.002  # extra thickness over the edge it sits on
    tooth_inset: float = 0.0065  # how far the base reaches back into the wall
    tooth_taper: float = 2.5  # base width / tip width
    tooth_tip_thinning: float = 0.5  # fraction of the thickness lost at the tip
    tooth_span: float = 0.9  # fraction of the cutting edge the teeth are spread over
    tooth_angle: float = 0.0  # extra bend of the teeth; negative outward
    # Mounting interface.
    mount_offset_x: float = 0.0  # neck shift from the middle of the back wall; + moves the body toward +x
    mount_standoff: float = 0.015  # gap from the mount plate to the back wall at the neck
    mount_angle: float = 0.0  # pitch of the body about +y; positive turns the mouth toward the flange
    mount_radius: float = 0.0375  # flange plate radius
    mount_plate_thickness: float = 0.008
    neck_radius_ratio: float = 0.6  # neck radius / mount radius (capped by the back wall's size)
    # Wear and deterioration.
    edge_blunting: float = 0.0  # chamfer of the cutting edge's outer corner; teeth shortened by it
    tooth_broken_fraction: float = 0.0  # share of teeth snapped off (at 25-60 % of their length)
    tooth_missing_fraction: float = 0.0  # share of teeth gone entirely
    material_loss: float = 0.0  # size of a chunk broken out of the rim (1 = 30 % of the body)
    material_loss_position: float = 0.0  # where along the rim perimeter, in [0, 1)
    floor_abrasion: float = 0.0  # fraction of the front wall's thickness worn away outside
    wear_seed: int = 0  # which teeth break, how the breaks and the chunk's outline look

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PARAMETER_NAMES: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(ScoopParams))

# Valid ranges (inclusive) checked by validate(): wider than the sampling distribution, so manual
# designs outside the training distribution still pass.
PARAMETER_RANGES: dict[str, tuple[float, float]] = {
    "height": (0.04, 0.25), "width": (0.03, 0.30), "depth": (0.03, 0.30),
    "mouth_opening": (0.5, 1.6), "mouth_tilt": (0.0, 0.7),
    "edge_crease": (0.0, 1.0), "vertex_crease": (0.0, 1.0),
    "front_linear": (-0.5, 0.5), "front_exponent": (0.1, 4.0), "front_offset": (-0.04, 0.04),
    "back_linear": (-0.5, 0.5), "back_exponent": (0.1, 4.0), "back_offset": (-0.04, 0.04),
    "side_linear": (-0.5, 0.5), "side_exponent": (0.1, 4.0), "side_offset": (-0.04, 0.04),
    "side_direction": (-1, 1), "plan_taper": (0.0, 0.6),
    "wall_thickness": (0.001, 0.012), "base_thickness_ratio": (0.5, 3.0),
    "has_lip": (0, 1), "lip_length": (0.002, 0.08), "lip_angle": (-0.8, 0.4), "lip_width": (0.1, 1.0),
    "lip_taper": (0.3, 1.0), "lip_tip_thickness": (0.2, 1.0),
    "has_teeth": (0, 1), "tooth_count": (1, 30), "tooth_length": (0.003, 0.06),
    "tooth_width": (0.002, 0.04), "tooth_thickness": (0.0, 0.01), "tooth_inset": (0.0, 0.02),
    "tooth_taper": (1.0, 6.0), "tooth_tip_thinning": (0.0, 0.9), "tooth_span": (0.2, 1.0),
    "tooth_angle": (-0.6, 0.6),
    "mount_offset_x": (-0.08, 0.08), "mount_standoff": (0.002, 0.06), "mount_angle": (-0.35, 0.35),
    "mount_radius": (0.02, 0.06), "mount_plate_thickness": (0.003, 0.02), "neck_radius_ratio": (0.2, 1.0),
    "edge_blunting": (0.0, 0.006), "tooth_broken_fraction": (0.0, 1.0), "tooth_missing_fraction": (0.0, 1.0),
    "material_loss": (0.0, 1.0), "material_loss_position": (0.0, 1.0), "floor_abrasion": (0.0, 0.7),
    "wear_seed": (0, 2**32 - 1),
}


# Seeds: tool_from_seed(seed) for seed in TRAINING_SEEDS is the training distribution; held-out
# procedural tools use fixed seeds >= HELDOUT_SEED_START, which training never draws.
TRAINING_SEEDS = range(0, 2**31)
HELDOUT_SEED_START = 2**31
MAX_SEED = 2**63 - 1

DEFAULT_DENSITY = 2700.0  # kg/m^3, aluminium

_INT_PARAMS = {"side_direction", "tooth_count", "wear_seed"}
_BOOL_PARAMS = {"has_lip", "has_teeth"}


def _check_values(params: ScoopParams) -> None:
    if not isinstance(params, ScoopParams):
        raise TypeError(f"expected ScoopParams, got {type(params).__name__}")
    for name in PARAMETER_NAMES:
        value = getattr(params, name)
        lo, hi = PARAMETER_RANGES[name]
        if name in _BOOL_PARAMS:
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name} must be a bool, got {value!r}")
            continue
        if name in _INT_PARAMS:
            if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
        elif not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(value, bool):
            raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {value!r}")
        if not (math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{name}={value!r} is out of range: valid range is [{lo}, {hi}]")
    if params.side_direction not in (-1, 1):
        raise ValueError(f"side_direction must be -1 or +1, got {params.side_direction}")
    if params.material_loss_position >= 1.0:
        raise ValueError("material_loss_position must be in [0, 1)")
    if params.tooth_broken_fraction + params.tooth_missing_fraction > 1.0:
        raise ValueError("tooth_broken_fraction + tooth_missing_fraction must not exceed 1, got "
                         f"{params.tooth_broken_fraction} + {params.tooth_missing_fraction}")


def is_training_seed(seed: int) -> bool:
    return int(seed) in TRAINING_SEEDS
