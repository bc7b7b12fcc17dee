"""The cell grid over all environments (spatial hashing into a periodic lattice per environment), the
spatial sort of particle storage into its order, and _CellGrid, which builds it."""

from __future__ import annotations

import warp as wp

# this file's kernels and functions join the package's one Warp module (see __init__)
MODULE = __package__


# Cell grid: the particles sorted by (environment, cell), with their positions in that order. Cells
# are cubes of a given width on a periodic lattice of dim^3 cells per environment; cell_start/end
# delimit each cell's run of the sorted order. Environments never share a cell, so a query needs no
# group filter (Warp's grouped hash grid binary-searches each of the 27 cells it visits), and a
# candidate's position is read from the sorted copy (a cell's particles lie side by side) before
# its index is.
@wp.func(module=MODULE)
def _cell_coord(value: float, inv_width: float):
    return int(wp.floor(wp.clamp(value * inv_width, -1.0e9, 1.0e9)))  # clamped: no overflow


@wp.func(module=MODULE)
def _cell_index(env: int, cx: int, cy: int, cz: int, dim: int):
    x = cx % dim
    y = cy % dim
    z = cz % dim
    if x < 0:
        x += dim
    if y < 0:
        y += dim
    if z < 0:
        z += dim
    return ((env * dim + z) * dim + y) * dim + x


@wp.kernel(module=MODULE)
def _cell_keys(x: wp.array(dtype=wp.vec3), n_per_env: int, inv_width: float, dim: int,
               keys: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32)):
    i = wp.tid()
    p = x[i]
    keys[i] = _cell_index(i // n_per_env, _cell_coord(p[0], inv_width), _cell_coord(p[1], inv_width),
                          _cell_coord(p[2], inv_width), dim)
    ids[i] = i


@wp.kernel(module=MODULE)
def _cell_ranges(keys: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32), x: wp.array(dtype=wp.vec3),
                 count: int, cell_start: wp.array(dtype=wp.int32), cell_end: wp.array(dtype=wp.int32),
                 sorted_x: wp.array(dtype=wp.vec3)):
    """After the sort: the first and one-past-last sorted index of each occupied cell (cell_end was
    zeroed, so an empty cell's range is empty whatever its stale start), and the sorted positions."""
    k = wp.tid()
    key = keys[k]
    if k == 0:
        cell_start[key] = k
    elif keys[k - 1] != key:
        cell_start[key] = k
    if k == count - 1:
        cell_end[key] = k + 1
    elif keys[k + 1] != key:
        cell_end[key] = k + 1
    sorted_x[k] = x[ids[k]]



@wp.kernel(module=MODULE)
def _gather_particles(order: wp.array(dtype=wp.int32), x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                      inv_mass: wp.array(dtype=float), counts: wp.array(dtype=wp.int32),
                      slow_substeps: wp.array(dtype=wp.int32), particle_id: wp.array(dtype=wp.int32),
                      path: wp.array(dtype=wp.vec3), x_out: wp.array(dtype=wp.vec3), v_out: wp.array(dtype=wp.vec3),
                      inv_mass_out: wp.array(dtype=float), counts_out: wp.array(dtype=wp.int32),
                      slow_out: wp.array(dtype=wp.int32), id_out: wp.array(dtype=wp.int32),
                      path_out: wp.array(dtype=wp.vec3), iterations: int):
    """Spatial sort: slot t receives the particle at slot order[t] (the cell grid's sorted order),
    with everything it carries from step to step; order[t] becomes t, since the grid now describes
    the sorted storage (each thread reads and writes only its own entry)."""
    t = wp.tid()
    s = order[t]
    x_out[t] = x[s]
    v_out[t] = v[s]
    inv_mass_out[t] = inv_mass[s]
    counts_out[t] = counts[s]
    slow_out[t] = slow_substeps[s]
    id_out[t] = particle_id[s]
    n = x.shape[0]
    for k in range(iterations):
        path_out[k * n + t] = path[k * n + s]
    order[t] = t


class _CellGrid:
    """The particles sorted by (environment, cell) on a periodic lattice of dim^3 cells per
    environment (see _cell_keys); rebuilt for a cell width by build() (capturable)."""

    # All environments' cells together: 2 x 128 MB of ranges at most, so 16 environments get 128^3
    # cells each. With 64 (2^24 cells) the period, 64 cells of 8.8 mm (56 cm), was shorter than a
    # settled 100k pile is wide (0.89 x 0.92 m): cells a period apart aliased, and a query's 27 cells
    # held 77 particles against 39 (benchmarks/bench_granular.py, start_candidates_per_query). With
    # 128: list builds 1.34 -> 1.09 ms, 4 x 4 steps 4.5% faster (16 x 100k, one H100).
    MAX_CELLS = 1 << 25

    def __init__(self, num_envs: int, n_per_env: int, dim: int, device):
        while num_envs * dim ** 3 > self.MAX_CELLS and dim > 8:
            dim //= 2
        self.dim, self.n_per_env, self.device = dim, n_per_env, device
        n = num_envs * n_per_env
        cells = num_envs * dim ** 3
        self.key_bits = max(1, int(cells - 1).bit_length())
        self.keys = wp.zeros(2 * n, dtype=wp.int32, device=device)  # radix sort needs twice the count
        self.sorted_ids = wp.zeros(2 * n, dtype=wp.int32, device=device)
        self.sorted_x = wp.zeros(n, dtype=wp.vec3, device=device)
        self.cell_start = wp.zeros(cells, dtype=wp.int32, device=device)
        self.cell_end = wp.zeros(cells, dtype=wp.int32, device=device)
        self.inv_width = 1.0

    def build(self, x: wp.array, width: float) -> None:
        n = x.shape[0]
        self.inv_width = 1.0 / width
        wp.launch(_cell_keys, n, [x, self.n_per_env, self.inv_width, self.dim, self.keys, self.sorted_ids],
                  device=self.device)
        wp.utils.radix_sort_pairs(self.keys, self.sorted_ids, n, end_bit=self.key_bits)
        self.cell_end.zero_()
        wp.launch(_cell_ranges, n, [self.keys, self.sorted_ids, x, n, self.cell_start, self.cell_end,
                                    self.sorted_x], device=self.device)

    def query_args(self) -> list:
        """What a kernel's traversal needs: sorted ids and positions, cell ranges, dim, 1 / width."""
        return [self.sorted_ids, self.sorted_x, self.cell_start, self.cell_end, self.dim, self.inv_width,
                self.n_per_env]
