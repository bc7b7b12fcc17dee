"""The training distribution of scoops: sample_tool_params (the executable truth), its description
SAMPLING_DISTRIBUTION and support SAMPLING_BOUNDS."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from regolith_sim.procedural.scoop.layout import _Layout, validate
from regolith_sim.procedural.scoop.params import ScoopParams

# The sampling distribution, as documentation (sample_tool_params is the executable truth).
# "N(m, s)" normal, "U(a, b)" uniform, "B(p)" Bernoulli; [a, b] the clip applied after drawing.
SAMPLING_DISTRIBUTION: dict[str, str] = {
    "height": "N(0.125, 0.01) [0.09, 0.16]", "width": "N(0.15, 0.01) [0.11, 0.19]",
    "depth": "N(0.15, 0.01) [0.11, 0.19]", "mouth_opening": "N(1.0, 0.2) [0.6, 1.4]",
    "mouth_tilt": "|N(0, 0.2)| [0, 0.5]",
    "edge_crease": "N(0.05, 0.2) [0, 1]", "vertex_crease": "N(0.025, 0.1) [0, 1]",
    "front_linear": "N(0, 0.1) [-0.4, 0.4]", "front_exponent": "N(0.6, 0.333) [0.15, 3]",
    "front_offset": "N(0, 0.01) [-0.03, 0.03]",
    "back_linear": "N(0, 0.1) [-0.4, 0.4]", "back_exponent": "N(0.5, 0.333) [0.15, 3]",
    "back_offset": "N(0, 0.01) [-0.03, 0.03]",
    "side_linear": "N(0, 0.14) [-0.4, 0.4]", "side_exponent": "N(0.5, 0.25) [0.15, 3]",
    "side_offset": "N(0, 0.01) [-0.03, 0.03]", "side_direction": "+1/-1 with B(0.5)",
    "plan_taper": "U(0, 0.3)",
    "wall_thickness": "U(0.002, 0.006)", "base_thickness_ratio": "U(1, 1.5)",
    "has_lip": "B(0.25)", "lip_length": "N(0.02, 0.01) [0.005, 0.05]",
    "lip_angle": "N(-0.25, 0.1) [-0.6, 0.2]", "lip_width": "N(0.6, 0.2) [0.2, 1]",
    "lip_taper": "U(0.7, 1)", "lip_tip_thickness": "U(0.4, 1)",
    "has_teeth": "B(0.1)", "tooth_count": "round(5 + N(6, 2)) [3, 20], lowered until the teeth fit",
    "tooth_length": "0.006 + N(0.012, 0.002) [0.008, 0.03]",
    "tooth_width": "0.003 + N(0.005, 0.001) [0.004, 0.014]",
    "tooth_thickness": "N(0.002, 0.0005) [0.0005, 0.004]",
    "tooth_inset": "0.004 + N(0.0025, 0.0025) [0.002, 0.012]", "tooth_taper": "1.5 + N(1, 0.5) [1, 5]",
    "tooth_tip_thinning": "U(0.2, 0.7)", "tooth_span": "U(0.75, 1)", "tooth_angle": "N(0, 0.1) [-0.3, 0.3]",
    "mount_offset_x": "N(0, 0.025), clipped to keep the neck on the back wall",
    "mount_standoff": "N(0.015, 0.005) [0.005, 0.03]",
    "mount_angle": "N(0, 0.0698), clipped to keep the body below the mount plate",
    "mount_radius": "0.0375", "mount_plate_thickness": "0.008", "neck_radius_ratio": "U(0.45, 0.8)",
    "edge_blunting": "worn (B(0.4)): U(0, 0.003), else 0",
    "tooth_broken_fraction": "worn: U(0, 0.4), else 0", "tooth_missing_fraction": "worn: U(0, 0.2), else 0",
    "material_loss": "worn and B(0.5): U(0.2, 1), else 0", "material_loss_position": "U(0, 1)",
    "floor_abrasion": "worn: U(0, 0.5), else 0", "wear_seed": "uniform integer in [0, 2**32)",
}

# Support of the sampling distribution: the clip bounds of the continuous draws. Manual designs
# outside these bounds can never come out of sample_tool_params.
SAMPLING_BOUNDS: dict[str, tuple[float, float]] = {
    "height": (0.09, 0.16), "width": (0.11, 0.19), "depth": (0.11, 0.19), "mouth_opening": (0.6, 1.4),
    "mouth_tilt": (0.0, 0.5), "front_linear": (-0.4, 0.4), "back_linear": (-0.4, 0.4),
    "side_linear": (-0.4, 0.4), "front_exponent": (0.15, 3.0), "back_exponent": (0.15, 3.0),
    "side_exponent": (0.15, 3.0), "front_offset": (-0.03, 0.03), "back_offset": (-0.03, 0.03),
    "side_offset": (-0.03, 0.03), "plan_taper": (0.0, 0.3), "wall_thickness": (0.002, 0.006),
    "base_thickness_ratio": (1.0, 1.5), "lip_length": (0.005, 0.05), "lip_angle": (-0.6, 0.2),
    "lip_width": (0.2, 1.0), "lip_taper": (0.7, 1.0), "lip_tip_thickness": (0.4, 1.0),
    "tooth_count": (1, 20), "tooth_length": (0.008, 0.03), "tooth_width": (0.004, 0.014),
    "tooth_thickness": (0.0005, 0.004), "tooth_inset": (0.002, 0.012), "tooth_taper": (1.0, 5.0),
    "tooth_tip_thinning": (0.2, 0.7), "tooth_span": (0.75, 1.0), "tooth_angle": (-0.3, 0.3),
    "mount_standoff": (0.005, 0.03), "mount_radius": (0.0375, 0.0375),
    "mount_plate_thickness": (0.008, 0.008), "neck_radius_ratio": (0.45, 0.8),
    "edge_blunting": (0.0, 0.003), "tooth_broken_fraction": (0.0, 0.4),
    "tooth_missing_fraction": (0.0, 0.2), "floor_abrasion": (0.0, 0.5),
}


def outside_training_support(params: ScoopParams) -> list[str]:
    """Parameters of params outside the sampling distribution's support (inactive lip and teeth
    parameters ignored): non-empty means no training seed can produce this tool."""
    out = []
    for name, (lo, hi) in SAMPLING_BOUNDS.items():
        inactive = (name.startswith("lip_") and not params.has_lip
                    or name.startswith("tooth_") and not params.has_teeth)
        if inactive:
            continue
        value = getattr(params, name)
        if not lo - 1e-12 <= value <= hi + 1e-12:
            out.append(f"{name}={value} not in [{lo}, {hi}]")
    return out


def sample_tool_params(rng: np.random.Generator) -> ScoopParams:
    """Draw one scoop from the training distribution (see SAMPLING_DISTRIBUTION).

    Every draw happens on every call in a fixed order, whether or not its feature is enabled, so a
    given generator state always maps to the same parameters.
    """
    for _attempt in range(100):
        try:
            params = _draw(rng)
            validate(params)
        except ValueError:
            continue  # a rare corner of the distribution that cannot be built; draw again
        return params
    raise RuntimeError("could not draw a valid scoop in 100 attempts")


def _draw(rng: np.random.Generator) -> ScoopParams:
    def normal(mean, std, lo, hi):
        return float(np.clip(rng.normal(mean, std), lo, hi))

    d: dict[str, Any] = {}
    d["height"] = normal(0.125, 0.01, 0.09, 0.16)
    d["width"] = normal(0.15, 0.01, 0.11, 0.19)
    d["depth"] = normal(0.15, 0.01, 0.11, 0.19)
    d["mouth_opening"] = normal(1.0, 0.2, 0.6, 1.4)
    d["mouth_tilt"] = float(np.clip(abs(rng.normal(0.0, 0.2)), 0.0, 0.5))
    d["edge_crease"] = normal(0.05, 0.2, 0.0, 1.0)
    d["vertex_crease"] = normal(0.025, 0.1, 0.0, 1.0)
    d["front_linear"] = normal(0.0, 0.1, -0.4, 0.4)
    d["front_exponent"] = normal(0.6, 0.333, 0.15, 3.0)
    d["front_offset"] = normal(0.0, 0.01, -0.03, 0.03)
    d["back_linear"] = normal(0.0, 0.1, -0.4, 0.4)
    d["back_exponent"] = normal(0.5, 0.333, 0.15, 3.0)
    d["back_offset"] = normal(0.0, 0.01, -0.03, 0.03)
    d["side_linear"] = normal(0.0, 0.14, -0.4, 0.4)
    d["side_exponent"] = normal(0.5, 0.25, 0.15, 3.0)
    d["side_offset"] = normal(0.0, 0.01, -0.03, 0.03)
    d["side_direction"] = 1 if rng.random() < 0.5 else -1
    d["plan_taper"] = float(rng.uniform(0.0, 0.3))
    d["wall_thickness"] = float(rng.uniform(0.002, 0.006))
    d["base_thickness_ratio"] = float(rng.uniform(1.0, 1.5))

    d["has_lip"] = bool(rng.random() < 0.25)
    d["lip_length"] = normal(0.02, 0.01, 0.005, 0.05)
    d["lip_angle"] = normal(-0.25, 0.1, -0.6, 0.2)
    d["lip_width"] = normal(0.6, 0.2, 0.2, 1.0)
    d["lip_taper"] = float(rng.uniform(0.7, 1.0))
    d["lip_tip_thickness"] = float(rng.uniform(0.4, 1.0))

    d["has_teeth"] = bool(rng.random() < 0.1)
    d["tooth_count"] = int(np.clip(round(5 + rng.normal(6.0, 2.0)), 3, 20))
    d["tooth_length"] = float(np.clip(0.006 + rng.normal(0.012, 0.002), 0.008, 0.03))
    d["tooth_width"] = float(np.clip(0.003 + rng.normal(0.005, 0.001), 0.004, 0.014))
    d["tooth_thickness"] = normal(0.002, 0.0005, 0.0005, 0.004)
    d["tooth_inset"] = float(np.clip(0.004 + rng.normal(0.0025, 0.0025), 0.002, 0.012))
    d["tooth_taper"] = float(np.clip(1.5 + rng.normal(1.0, 0.5), 1.0, 5.0))
    d["tooth_tip_thinning"] = float(rng.uniform(0.2, 0.7))
    d["tooth_span"] = float(rng.uniform(0.75, 1.0))
    d["tooth_angle"] = normal(0.0, 0.1, -0.3, 0.3)

    d["mount_offset_x"] = float(rng.normal(0.0, 0.025))
    d["mount_standoff"] = normal(0.015, 0.005, 0.005, 0.03)
    d["mount_angle"] = float(rng.normal(0.0, 0.0698))
    d["mount_radius"] = 0.0375
    d["mount_plate_thickness"] = 0.008
    d["neck_radius_ratio"] = float(rng.uniform(0.45, 0.8))

    worn = rng.random() < 0.4
    chunk = rng.random() < 0.5
    blunting = float(rng.uniform(0.0, 0.003))
    broken = float(rng.uniform(0.0, 0.4))
    missing = float(rng.uniform(0.0, 0.2))
    loss = float(rng.uniform(0.2, 1.0))
    abrasion = float(rng.uniform(0.0, 0.5))
    d["edge_blunting"] = blunting if worn else 0.0
    d["tooth_broken_fraction"] = broken if worn else 0.0
    d["tooth_missing_fraction"] = missing if worn else 0.0
    d["material_loss"] = loss if (worn and chunk) else 0.0
    d["material_loss_position"] = float(rng.uniform(0.0, 1.0))
    d["floor_abrasion"] = abrasion if worn else 0.0
    d["wear_seed"] = int(rng.integers(0, 2**32))

    params = ScoopParams(**d)
    # Consistency fixes that depend on the shape: fit the teeth, keep the neck on the back wall and
    # the body below the mount plate.
    layout = _Layout(params, check=False)
    edge_length = layout.cutting_edge_length()
    max_teeth = int(params.tooth_span * edge_length * 0.9 / params.tooth_width)
    lo, hi = layout.mount_offset_range()
    params = dataclasses.replace(
        params,
        tooth_count=int(np.clip(params.tooth_count, 1, max(max_teeth, 1))),
        mount_offset_x=float(np.clip(params.mount_offset_x, lo, hi)) if lo <= hi else params.mount_offset_x)
    lo, hi = _Layout(params, check=False).mount_angle_range()
    return dataclasses.replace(params, mount_angle=float(np.clip(params.mount_angle, lo, hi)))
