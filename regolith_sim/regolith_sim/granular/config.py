"""The granular solver's settings (GranularConfig) and the shapes it is given: terrain, pedestal, tool."""

from __future__ import annotations

import dataclasses

import numpy as np

FAR = 1.0e3  # SDF value returned outside a tool's grid: no contact


@dataclasses.dataclass(frozen=True)
class GranularConfig:
    particles_per_env: int = 5000
    radius: float = 0.004  # m
    substeps: int = 4  # per physics step
    # Contact iterations per substep. The iterations, more than the substeps, carry a pile's weight to
    # the ground and set how steep it stays: at mu 0.9, 3000-particle piles stand at 23.7 deg with
    # 4 x 4 and 24.0 with 2 x 4, at 18.6-21.7 deg with 2 iterations (CUDA, seeds 0-3,
    # benchmarks/results/solver_settings.json). 2 x 4 runs 1.6x as fast (16 envs x 100k on one H100,
    # 2026-12-22: 1.03x real time, 4 x 4 0.66x; README) and passes all of tests/test_granular.py on
    # CUDA (on the CPU all but the comparison of a resting pile with and without quiet particles
    # skipped, just outside its bounds): the setting of the paper's scale (the default of
    # scripts/train_excavation.py). 4 x 4 stays the default here, the physical validation's.
    iterations: int = 4
    relaxation: float = 1.0  # Jacobi over-relaxation, capped at a pair's full correction; 1 = plain averaging
    kinetic_friction_ratio: float = 0.85  # mu_k = ratio * mu_s
    cohesion_range: float = 0.2  # as a fraction of the radius
    # Sleep below sleep_threshold x |g| h, the speed gravity adds in one substep (0 disables sleeping).
    # Below 1 a particle that gravity alone accelerates never sleeps; resting particles whose contacts
    # the Jacobi solve leaves slightly unresolved (jitter of order |g| h) do.
    sleep_threshold: float = 0.4
    # Substeps in a row a particle must be that slow before it sleeps: a slide that starts slowly
    # gains less than the threshold in its first substeps and, put back each time, would never start
    # (at 3 substeps x 2 iterations a particle on a 25 deg incline with mu 0.3 did; 1 = at once).
    # And a particle put to sleep before its contacts have settled passes on, at every substep, the
    # unsettled corrections of the substep it froze in: what lies below feels that instead of its
    # weight. A held scoop of 400 particles (cohesion 0 to 0.4) felt 0.944-1.067 x its contents'
    # weight after 4 slow substeps, 0.974-1.009 x after 16 (0.2 x |g| h and 8: 0.983-1.003, but a
    # settled pile's dig 16% slower on the CPU, against 2% for 16).
    sleep_substeps: int = 16
    max_speed: float = 4.0  # m/s, and never more than 0.9 r per substep
    shape_restitution: float = 0.0  # position-based contacts: perfectly inelastic
    # Cells per axis of each environment's (periodic) cell grid; 0: 128 on CUDA, 64 on CPU, halved
    # while all environments' cells would exceed 2^25 (_CellGrid.MAX_CELLS: 128 up to 16
    # environments, 64 up to 128). A period shorter than the pile is wide aliases cells far apart
    # into one query: more candidates, the same lists (the distance test drops them). Every build clears
    # the ends of all cells, 4 bytes each: more than the kernels of a few thousand particles on a CPU
    # at 128 (64 there: 1.10-1.15x faster steps at 3k-20k particles, the same trajectory: a cell
    # shared by distant points only adds candidates that the distance test drops).
    hash_grid_dim: int = 0
    # Cell width over the lists' base radius: with 1 a query visits 27 cells holding about 6 times
    # the candidates its sphere does; smaller cells visit more cells for fewer candidates.
    grid_cell_ratio: float = 1.0
    # Shock propagation (1/m): in the particle-particle solve the lower particle of a pair counts as
    # exp(shock_propagation * dz) times heavier, so stacks stop compressing like a soft fluid under
    # Jacobi iterations. It breaks the transmission of weight through stacks (a scoop would feel only
    # its bottom layer), so it is off (0) for simulation and used only to form piles (pile.py);
    # with 0, pair corrections are exactly equal and opposite.
    shock_propagation: float = 0.0
    # Neighbour (Verlet) lists. A pair is listed when its distance is below the interaction distance
    # (contact plus cohesion range) plus a skin for the motion until the next build.
    # - "always": a fixed skin of neighbor_margin * radius, lists rebuilt every physics step.
    # - "adaptive": rebuilt every neighbor_steps physics steps (more often while a tool moves fast
    #   or speeds up: GranularSolver._build_span), and each pair gets the skin its own motion over
    #   them needs (T = those steps x dt):
    #   adaptive_skin_floor * radius plus adaptive_speed_factor x T x (the speed at which it closes,
    #   the radial part of its relative velocity, plus the surface speed of a tool near either
    #   particle; the factor allows for contacts changing velocities within the step; the floor,
    #   for resting particles that a push sets moving). Resting particles, most of a pile, list
    #   little more than their touching neighbours (10 a particle in a settled pile against 16 with
    #   a fixed skin of one radius), while fast pairs get wider skins than a fixed one gives them.
    #   The particle moving fastest (by own plus tool speed) finds each pair in its cell grid query;
    #   where the slower one's narrower query cannot see it, it enters the pair into the slower one's
    #   list too, so every list stays symmetric. The host decides which steps build from the
    #   cadence and the tool speeds it sends, reading nothing back (one captured CUDA graph for
    #   each kind of step).
    # - "auto": "adaptive" on CUDA; on the CPU the fixed skin, rebuilt only once some particle may
    #   move more than half the skin since the last build by the end of the coming step (its
    #   displacement so far plus the fastest particle's speed, doubled, times dt: no pair can then
    #   close the skin unseen unless a contact more than doubles a particle's speed within one step).
    #   That test reads two numbers back per step, which a CUDA graph cannot; a pile at rest skips
    #   most builds with it on the CPU.
    neighbor_margin: float = 1.0
    adaptive_skin_floor: float = 0.25
    adaptive_speed_factor: float = 1.5
    neighbor_steps: int = 1  # adaptive lists: physics steps per build
    max_neighbors: int = 48  # per particle and build; more are dropped and counted (lost_neighbors)
    neighbor_rebuild: str = "auto"  # "auto" | "always" | "adaptive"
    # Keep the particles stored in cell order: every list build permutes what each particle carries
    # (position, velocity, inverse mass, contact count, sleep counter) into the order of the cell
    # grid it just sorted, so the threads of a warp handle neighbouring particles and their gathers
    # of neighbours' data hit the same cache lines. Indices seen from the host (positions(),
    # set_state(), ...) stay those set_state() gave: particle_id maps storage slots back to them.
    # 16 envs x 100k on an H200: device steps 3-6% faster (piles spawn in lattice order, which
    # already gave most of the locality); on a 2-core CPU, 20k particles: the same within noise.
    spatial_sort: bool = True
    # Adaptive lists: a resting particle keeps its list at a build instead of querying the cell grid
    # again (asleep, away from the tool, within keep_drift * radius of where its list was built);
    # the particles that do query enter themselves into a kept list that lacks them. A settled pile
    # is asleep but where a tool digs, so most of a build's queries go. Storage is then sorted only
    # at every sort_every-th build (a sort renumbers the particles and every list is built anew);
    # between sorts the particles that move (a few near the tool) drift out of cell order.
    keep_resting_lists: bool = True
    keep_drift: float = 0.02
    sort_every: int = 8
    # Skip quiet particles (asleep, and so is every listed neighbour) in each substep's contact
    # pass and shape projections (see the module's docstring): 94% of a settled 20k pile after
    # 0.2 s at rest (CPU), as many asleep as without skipping (98%), positions within 1e-5 m.
    # Once a tool has woken a pile, fewer are quiet: 11% of that pile after a plate pushed 20 cm
    # through it (as many awake as without skipping). None: on the CPU (a settled pile's dig 2.0-2.4x
    # as fast), off on CUDA, where skipping made every scene measured slower, 16 x 100k at 4 x 4 on
    # one H200 (benchmarks/bench_granular.py): the plate's dig by 6%, the collapse by 2-3%, even the
    # pile at rest with 56% quiet by 4-5%. A warp of 32 threads saves only where all are quiet, and
    # marking them costs a pass over the lists each substep.
    skip_quiet: bool | None = None
    cuda_graph: bool = True  # capture each physics step in a CUDA graph on CUDA devices



@dataclasses.dataclass
class ToolGeometry:
    """A tool's signed distance grid (tool/flange frame): values (nx, ny, nz), negative inside."""

    origin: np.ndarray  # (3,) m, position of voxel (0, 0, 0)
    voxel: float  # m
    values: np.ndarray  # (nx, ny, nz) float32


@dataclasses.dataclass
class TerrainGrid:
    """A heightfield: heights[j, i] is the surface z at (origin_x + i cell, origin_y + j cell)."""

    origin: np.ndarray  # (2,) m
    cell: float  # m
    heights: np.ndarray  # (ny, nx) float32


@dataclasses.dataclass
class Pedestal:
    center: tuple = (0.0, 0.0, -0.075)
    half_extents: tuple = (0.12, 0.12, 0.075)
