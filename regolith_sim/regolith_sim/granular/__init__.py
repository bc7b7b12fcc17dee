"""Granular regolith: position-based dynamics of equal spheres in NVIDIA Warp, many environments at once.

Method (Macklin et al. 2014, "Unified Particle Physics for Real-Time Applications", granular
section; substepping after Macklin et al. 2019, "Small Steps in Physics Simulation"):

Each physics step is split into `substeps`. Per substep of length h:
  1. predict:      v += g h;  x_prev = x;  x += v h   (displacement clamped to keep contacts resolvable)
  2. neighbours:   (before a step's substeps, every step or every few) lists of the pairs within
                   the interaction distance plus a skin for the motion until the next build, fixed or
                   per pair (GranularConfig.neighbor_rebuild), from one cell grid over all
                   environments, keyed by environment so that environments never interact although
                   they overlap in space (one launch for all environments)
  3. `iterations` x
       particle-particle contacts, Jacobi: each particle gathers the corrections of all its
         contacts (non-penetration, static/kinetic friction at position level, cohesion), scaled
         by min(relaxation / max(n_i, n_j), 1) with the contact counts n of the previous iteration
         (over-relaxation never pushes a pair past its own full correction). Using
         the same factor for both particles of a pair keeps each pair's correction equal and
         opposite (mass-weighted), so particle-particle contacts conserve momentum exactly.
       particle-shape contacts (terrain heightfield, pedestal box, patch walls, the moving tool
         as a signed distance field), projected per particle. The tool is kinematic during the
         substeps (it moves with the MuJoCo body's velocity); every correction it applies is an
         impulse m dx / h on the particle, and minus that impulse goes to the tool.
  4. velocities:   v = (x - x_prev) / h; a particle slower than `sleep_speed` for `sleep_substeps`
                   substeps in a row that rests on other particles and does not touch the tool is put
                   back where it was (sleeping, Macklin 2014, 4.5), which stops the slow creep of a
                   Jacobi-solved pile; free-flying particles and particles the tool pushes never sleep
  Quiet particles (GranularConfig.skip_quiet, on the CPU): a sleeping particle whose listed
  neighbours all sleep too would only be put back where it was at the substep's end, so each
  substep marks them first and skips their contact pass and shape projections. Their sleeping neighbours still see them
  move within the substep as they would: a quiet particle replays where it stood after each
  iteration of the last substep in which it was solved (its neighbourhood asleep, every substep
  of a sleeping region repeats the one before). Without the replay, sleeping particles at the
  quiet region's edge (held by a still neighbour against the sag of the others) woke, and the
  quiet region shrank from 94% to 50% of a settled pile. The tool is still tested against quiet
  particles; one it touches is solved and wakes. Awake particles never neighbour a quiet one (an
  awake neighbour makes a particle not quiet), so they move as without skipping.

Friction at position level (Macklin 2014, eq. 24): with penetration d and relative tangential
displacement dt over the substep, remove dt entirely if |dt| < mu_s d (static), else remove
min(mu_k d / |dt|, 1) of it (kinetic). Spheres have no rotational state here, so friction also stands
in for rolling resistance; the pile's angle of repose grows with mu (checked in the tests).

Cohesion is dimensionless, a Bond number: a pair whose gap |xi - xj| - 2r lies in (0, cohesion_range)
attracts with a force of cohesion x (one particle's weight), applied at position level as a pull of
cohesion * |g| h^2 per substep (a share at each iteration, never more than the gap), split by inverse
mass. This is a weak, short-range attraction like the van der Waals forces of fine regolith; it
depends on neither the substep length nor the iteration count.

All environments have the same particle count N; particle i belongs to environment i // N. Arrays
are flat (E * N); per-environment parameters (material, gravity, terrain, tool) are indexed by e.

Modules: config (GranularConfig, the shapes), grid (cell grid, spatial sort), neighbours (Verlet lists),
contacts (particle-particle and particle-shape), integration (predict, velocities, sleep), tools (the
kinematic tools' inputs), solver (GranularSolver). Their kernels all register in one Warp module, this
package's: one compile, one entry in Warp's kernel cache, one set of options.
"""

import warp as wp

wp.config.quiet = True
# Nothing here is differentiated: no adjoint kernels (half the compile time of this module). Fast
# math applies to CUDA only (approximate division and square root, denormals flushed): 1.09-1.13x
# faster steps of 16 x 100k particles on an H200; both threads of a pair still compute the same
# values from the same inputs, so pair corrections stay equal and opposite.
wp.set_module_options({"enable_backward": False, "fast_math": True})

from regolith_sim.granular.config import FAR, GranularConfig, Pedestal, TerrainGrid, ToolGeometry  # noqa: E402
from regolith_sim.granular.solver import GranularSolver  # noqa: E402

__all__ = ["FAR", "GranularConfig", "GranularSolver", "Pedestal", "TerrainGrid", "ToolGeometry"]
