"""Procedural lunar terrain: determinism, bounded heights, craters, queries and the MuJoCo hfield."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from regolith_sim.procedural import terrain as terrainlib
from regolith_sim.procedural.terrain import TerrainParams, flat_terrain, terrain_from_seed

SEEDS = range(12)


@pytest.fixture(scope="module")
def terrains():
    return {seed: terrain_from_seed(seed) for seed in SEEDS}


def test_same_seed_same_terrain(terrains):
    again = terrain_from_seed(3)
    np.testing.assert_array_equal(again.heights, terrains[3].heights)
    np.testing.assert_array_equal(again.craters, terrains[3].craters)
    assert not np.array_equal(terrains[4].heights, terrains[3].heights)


def test_grid_covers_the_workspace(terrains):
    for terrain in terrains.values():
        assert terrain.heights.dtype == np.float32
        ny, nx = terrain.heights.shape
        assert (len(terrain.y), len(terrain.x)) == (ny, nx)
        assert terrain.cell_size == pytest.approx(0.005)
        assert terrain.x_min <= 0.1 and terrain.x_max >= 0.95
        assert terrain.y_min <= -0.45 and terrain.y_max >= 0.45
    custom = terrain_from_seed(0, x_range=(0.0, 1.0), y_range=(-0.5, 0.5), cell_size=0.01)
    assert custom.heights.shape == (101, 101)
    assert (custom.x_min, custom.x_max, custom.y_min, custom.y_max) == pytest.approx((0.0, 1.0, -0.5, 0.5))


def test_heights_stay_within_a_few_centimeters_of_ground(terrains):
    for terrain in terrains.values():
        p = terrain.params
        relief = terrain.heights - p.ground_z
        assert relief.min() >= -p.max_depth - 1e-6 and relief.max() <= p.max_height + 1e-6
        assert relief.max() - relief.min() > 0.01  # there is real relief
        assert np.all(np.isfinite(terrain.heights))
    lowered = terrain_from_seed(0, ground_z=-0.25)
    np.testing.assert_allclose(lowered.heights + 0.10, terrains[0].heights, atol=1e-6)


def test_flat_around_the_pedestal(terrains):
    for terrain in terrains.values():
        p = terrain.params
        reach = p.pedestal_half_width + p.flat_margin
        X, Y = np.meshgrid(terrain.x, terrain.y)
        near = (np.abs(X) <= reach) & (np.abs(Y) <= reach)
        np.testing.assert_array_equal(terrain.heights[near], np.float32(p.ground_z))


def test_crater_centers_are_lower_than_their_rims(terrains):
    n = 0
    angles = np.linspace(0.0, 2 * np.pi, 72, endpoint=False)
    for terrain in terrains.values():
        assert len(terrain.craters) >= 1
        for cx, cy, radius, depth, rim in terrain.craters:
            center = terrain.height_at(np.array([cx, cy]))
            rim_points = np.stack([cx + radius * np.cos(angles), cy + radius * np.sin(angles)], 1)
            ring = terrain.height_at(rim_points)
            assert center < ring.mean() - 0.2 * (depth + rim), (cx, cy, radius)
            assert center < np.median(ring)
            n += 1
    assert n >= 30


def test_rocks_are_bumps(terrains):
    terrain = terrains[1]
    assert len(terrain.rocks) > 10
    bumps = 0
    for x, y, a, _b, _yaw, height in terrain.rocks:
        top = terrain.height_at(np.array([x, y]))
        around = terrain.height_at(np.array([[x + 2.5 * a, y], [x - 2.5 * a, y],
                                             [x, y + 2.5 * a], [x, y - 2.5 * a]]))
        bumps += top > around.mean() + 0.5 * height
    assert bumps >= 0.8 * len(terrain.rocks)


def test_height_and_normal_queries(terrains):
    terrain = terrains[2]
    h = terrain.cell_size
    # Exact at grid nodes; linear along a cell edge; vectorized over any leading shape.
    j, i = 37, 91
    node = np.array([terrain.x[i], terrain.y[j]])
    assert terrain.height_at(node) == pytest.approx(terrain.heights[j, i], abs=1e-7)
    mid = terrain.height_at(node + [0.5 * h, 0.0])
    assert mid == pytest.approx(0.5 * (terrain.heights[j, i] + terrain.heights[j, i + 1]), abs=1e-7)
    grid = np.stack(np.meshgrid(np.linspace(0.2, 0.9, 5), np.linspace(-0.4, 0.4, 3)), -1)  # (3, 5, 2)
    assert terrain.height_at(grid).shape == (3, 5)
    normals = terrain.normal_at(grid)
    assert normals.shape == (3, 5, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=-1), 1.0)
    assert np.all(normals[..., 2] > 0.5)
    # The normal matches the slope of the height field.
    p = np.array([0.4321, 0.1137])  # inside a cell: the bilinear surface is smooth there
    eps = 1e-5
    slope = np.array([terrain.height_at(p + [eps, 0]) - terrain.height_at(p - [eps, 0]),
                      terrain.height_at(p + [0, eps]) - terrain.height_at(p - [0, eps])]) / (2 * eps)
    expected = np.array([-slope[0], -slope[1], 1.0]) / np.linalg.norm([-slope[0], -slope[1], 1.0])
    np.testing.assert_allclose(terrain.normal_at(p), expected, atol=1e-6)
    assert terrain.height_above(np.array([0.4321, 0.1137, 0.0])) == pytest.approx(-terrain.height_at(p))
    # Outside the patch the edge values continue.
    edge = terrain.height_at(np.array([terrain.x_max, 0.0]))
    assert terrain.height_at(np.array([5.0, 0.0])) == pytest.approx(edge)


def test_flat_terrain():
    flat = flat_terrain(ground_z=-0.15)
    np.testing.assert_array_equal(flat.heights, np.float32(-0.15))
    np.testing.assert_allclose(flat.normal_at(np.array([[0.5, 0.0], [0.9, 0.3]])), [[0, 0, 1], [0, 0, 1]])
    assert len(flat.craters) == 0 and len(flat.rocks) == 0


def _compiled_with(terrain):
    spec = mujoco.MjSpec()
    field = terrain.to_mujoco_hfield()
    field.add_to_spec(spec, "terrain")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return field, model, data


def _ray_height(model, data, x, y):
    geom = np.array([-1], dtype=np.int32)
    dist = mujoco.mj_ray(model, data, np.array([x, y, 1.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geom)
    assert geom[0] >= 0, (x, y)
    return 1.0 - dist


@pytest.mark.parametrize("kind", ["seeded", "flat"])
def test_mujoco_heightfield_reproduces_the_terrain(kind, terrains):
    terrain = terrains[5] if kind == "seeded" else flat_terrain()
    field, model, data = _compiled_with(terrain)
    assert (field.nrow, field.ncol) == terrain.heights.shape
    assert field.elevation.min() >= 0.0 and field.elevation.max() <= 1.0
    assert model.hfield_nrow[0] == field.nrow and model.hfield_ncol[0] == field.ncol
    np.testing.assert_allclose(model.hfield_size[0], field.size)
    rng = np.random.default_rng(0)
    # At grid nodes MuJoCo's triangulated surface and the bilinear one coincide.
    for j, i in zip(rng.integers(1, field.nrow - 1, 25), rng.integers(1, field.ncol - 1, 25)):
        x, y = terrain.x[i], terrain.y[j]
        assert _ray_height(model, data, x, y) == pytest.approx(terrain.heights[j, i], abs=2e-5)
    # Between nodes they differ by the choice of triangle diagonal only.
    for x, y in rng.uniform([0.1, -0.45], [0.95, 0.45], (25, 2)):
        expected = float(terrain.height_at(np.array([x, y])))
        assert _ray_height(model, data, x, y) == pytest.approx(expected, abs=2e-3)


def test_terrain_parameters_are_validated():
    for change in (dict(cell_size=0.0), dict(noise_octaves=0), dict(crater_depth_ratio=0.5),
                   dict(x_range=(0.0, 0.001)), dict(crater_max_depth=0.1)):
        with pytest.raises(ValueError):
            terrainlib.generate_terrain(dataclasses.replace(TerrainParams(), **change))
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError):
            terrain_from_seed(bad)
