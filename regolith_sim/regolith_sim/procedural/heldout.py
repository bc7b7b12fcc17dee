"""The named tools: the 8 held-out evaluation tools, the specialist's tool, and tool_by_name().

Held-out set (paper: 4 procedural variants + 4 manual designs, never seen in training):
- 4 procedural tools at fixed seeds >= HELDOUT_SEED_START (training draws seeds below it);
- 4 manual designs whose parameters lie outside the training distribution's support (a depth of
  5 cm, a width of 6 cm, sharp creases, big teeth...), so no training seed can produce them.
The specialist agent trains on one static tool, the distribution's central scoop.
"""

from __future__ import annotations

import dataclasses
import functools

from regolith_sim.procedural.scoop import HELDOUT_SEED_START, MAX_SEED, ScoopParams, Tool, generate_tool, tool_from_seed

# Seeds picked for variety among the first ones outside the training range (a plain scoop, a
# lipped one, a worn toothed one and a worn one with a broken rim).
HELDOUT_PROCEDURAL_SEEDS: dict[str, int] = {
    "pcg_a": HELDOUT_SEED_START + 4,
    "pcg_b": HELDOUT_SEED_START + 1,
    "pcg_c": HELDOUT_SEED_START + 2,
    "pcg_d": HELDOUT_SEED_START + 14,
}

MANUAL_DESIGNS: dict[str, ScoopParams] = {
    # A wide, shallow pan with a long straight blade: sharp creases, almost no walls.
    "flat_shovel": ScoopParams(
        height=0.06, width=0.18, depth=0.11, mouth_opening=1.05, edge_crease=0.95, vertex_crease=0.9,
        front_linear=0.0, back_linear=-0.35, back_exponent=1.0, side_linear=-0.3, side_exponent=1.0,
        wall_thickness=0.003, has_lip=True, lip_length=0.045, lip_angle=-0.12, lip_width=1.0,
        lip_taper=1.0, lip_tip_thickness=0.35, mount_standoff=0.012, neck_radius_ratio=0.5,
        mouth_tilt=0.6),
    # A boxy excavator bucket with a cut-back rim and six big teeth.
    "toothed_bucket": ScoopParams(
        height=0.13, width=0.16, depth=0.14, edge_crease=0.75, vertex_crease=0.6, mouth_tilt=0.55,
        front_linear=-0.1, front_exponent=1.0, back_linear=0.05, wall_thickness=0.005,
        has_teeth=True, tooth_count=6, tooth_length=0.035, tooth_width=0.016, tooth_thickness=0.004,
        tooth_inset=0.012, tooth_taper=2.2, tooth_tip_thinning=0.6, tooth_span=0.95, tooth_angle=-0.1,
        mount_standoff=0.02),
    # A deep, fully rounded bowl.
    "deep_round_scoop": ScoopParams(
        height=0.15, width=0.15, depth=0.24, mouth_opening=1.15, edge_crease=0.0, vertex_crease=0.0,
        front_linear=-0.15, front_exponent=1.5, back_linear=-0.15, back_exponent=1.5, side_linear=-0.2,
        side_exponent=1.5, wall_thickness=0.003, mount_standoff=0.02),
    # A narrow, long trenching scoop with three teeth.
    "narrow_trenching_scoop": ScoopParams(
        height=0.09, width=0.06, depth=0.2, mouth_opening=0.9, edge_crease=0.5, vertex_crease=0.5,
        front_linear=0.1, front_exponent=1.0, side_linear=0.1, wall_thickness=0.003,
        has_teeth=True, tooth_count=3, tooth_length=0.02, tooth_width=0.009, tooth_thickness=0.002,
        tooth_inset=0.006, tooth_taper=3.0, tooth_span=0.8, mount_standoff=0.02, mount_offset_x=-0.03,
        neck_radius_ratio=0.5),
}

HELDOUT_NAMES: tuple[str, ...] = tuple(HELDOUT_PROCEDURAL_SEEDS) + tuple(MANUAL_DESIGNS)
_VALID_SPECS = "give 'seed:<n>', 'specialist' or one of " + ", ".join(HELDOUT_NAMES)
SPECIALIST_NAME = "specialist"
SPECIALIST_PARAMS = ScoopParams()  # the distribution's central scoop


@functools.lru_cache(maxsize=None)
def _named_tool(name: str) -> Tool:
    if name in HELDOUT_PROCEDURAL_SEEDS:
        return dataclasses.replace(tool_from_seed(HELDOUT_PROCEDURAL_SEEDS[name]), name=name)
    if name in MANUAL_DESIGNS:
        return generate_tool(MANUAL_DESIGNS[name], name=name)
    if name == SPECIALIST_NAME:
        return generate_tool(SPECIALIST_PARAMS, name=SPECIALIST_NAME)
    raise KeyError(name)


def heldout_tools() -> dict[str, Tool]:
    """The 8 held-out evaluation tools by name (procedural first, then manual designs)."""
    return {name: _named_tool(name) for name in HELDOUT_NAMES}


def specialist_tool() -> Tool:
    """The specialist agent's single static tool."""
    return _named_tool(SPECIALIST_NAME)


def tool_by_name(spec: str) -> Tool:
    """Resolve the ResetEpisode `tool` string: "seed:<n>", a held-out name, or "specialist"."""
    if not isinstance(spec, str):
        raise ValueError(f"tool spec must be a string, got {type(spec).__name__}")
    spec = spec.strip()
    if not spec:
        raise ValueError(f"empty tool spec: {_VALID_SPECS}")
    if spec.startswith("seed:"):
        text = spec[len("seed:"):]
        if not text.isdigit():
            raise ValueError(f"bad tool spec {spec!r}: expected seed:<n> with 0 <= n <= {MAX_SEED}")
        seed = int(text)
        if seed > MAX_SEED:
            raise ValueError(f"bad tool spec {spec!r}: seed must be <= {MAX_SEED}")
        return tool_from_seed(seed)
    if spec == SPECIALIST_NAME or spec in HELDOUT_NAMES:
        return _named_tool(spec)
    raise ValueError(f"unknown tool {spec!r}: {_VALID_SPECS}")
