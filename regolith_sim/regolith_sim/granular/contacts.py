"""Contacts, projected at position level: particle-particle (Jacobi, with friction and cohesion) and
particle-shape (tool SDF, pedestal box, terrain heightfield, patch walls), and the quiet particles that
skip them."""

from __future__ import annotations

import warp as wp

from regolith_sim.granular.config import FAR
from regolith_sim.granular.neighbours import _list_slot

# this file's kernels and functions join the package's one Warp module (see __init__)
MODULE = __package__


@wp.func(module=MODULE)
def _friction_correction(rel: wp.vec3, normal: wp.vec3, penetration: float, mu_s: float, mu_k: float):
    tangential = rel - normal * wp.dot(rel, normal)
    t_len = wp.length(tangential)
    if t_len <= 0.0:
        return wp.vec3()
    if t_len < mu_s * penetration:
        return -tangential
    return -tangential * wp.min(mu_k * penetration / t_len, 1.0)


@wp.kernel(module=MODULE)
def _mark_quiet(neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
                extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
                slow_substeps: wp.array(dtype=wp.int32), sleep_substeps: int, quiet: wp.array(dtype=wp.int32)):
    """quiet[i] = 1 where particle i sleeps and so does every particle in its list (at a substep's
    start, before anything moves)."""
    i = wp.tid()
    quiet[i] = 0
    if slow_substeps[i] < sleep_substeps:
        return
    n = neighbor_count.shape[0]
    own = neighbor_count[i]
    for k in range(own + wp.min(extra_count[i], extra_slots)):
        if slow_substeps[neighbors[_list_slot(k, own, max_neighbors) * n + i]] < sleep_substeps:
            return
    quiet[i] = 1


@wp.kernel(module=MODULE)
def _particle_contacts(neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
                       extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
                       x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3),
                       inv_mass: wp.array(dtype=float), counts_prev: wp.array(dtype=wp.int32),
                       friction: wp.array(dtype=float), cohesion: wp.array(dtype=float),
                       gravity: wp.array(dtype=wp.vec3), h2_per_iteration: float, n_per_env: int,
                       radius: float, cohesion_gap: float, kinetic_ratio: float, relaxation: float,
                       shock: float, quiet: wp.array(dtype=wp.int32), delta: wp.array(dtype=wp.vec3),
                       counts: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if quiet[i] != 0:  # no correction; its count stands for the averaging of its neighbours
        delta[i] = wp.vec3()
        counts[i] = counts_prev[i]
        return
    n = neighbor_count.shape[0]
    e = i // n_per_env
    xi = x[i]
    wi = inv_mass[i]
    ci = counts_prev[i]
    mu_s = friction[e]
    mu_k = kinetic_ratio * mu_s
    # the pull of cohesion x weight over a substep, spread over its iterations: applied in full at
    # each one, a lone pair's pull grew with the iteration count (4 x 4 pulled 4 x the Bond number)
    cohesion_pull = cohesion[e] * wp.length(gravity[e]) * h2_per_iteration
    dxi = xi - x_prev[i]
    contact_dist = 2.0 * radius
    reach = contact_dist + cohesion_gap
    correction = wp.vec3()
    n_contacts = int(0)
    own = neighbor_count[i]
    # Few instructions per neighbour: neither memory nor latency bounds this pass
    # (benchmarks/bench_contact_kernel.py); the squared-distance reach test, one reciprocal and one
    # division made whole steps 2% faster on an H200. Both threads of a pair compute the same values
    # (d2, dist, wi + wj) and exactly opposite normals, so pair corrections stay equal and opposite.
    for k in range(own + wp.min(extra_count[i], extra_slots)):
        j = neighbors[_list_slot(k, own, max_neighbors) * n + i]
        xj = x[j]
        d = xi - xj
        d2 = wp.dot(d, d)
        if d2 >= reach * reach or d2 < 1.0e-18:
            continue  # most listed neighbours: decided before reading anything else of j, and no root
        wj = inv_mass[j]
        if wi + wj == 0.0:
            continue
        inv_dist = 1.0 / wp.sqrt(d2)
        dist = d2 * inv_dist
        normal = d * inv_dist
        # i's share of the pair's correction by inverse mass; with shock propagation the lower
        # particle counts as heavier by exp(shock * height difference) (Macklin et al. 2014, 5.4)
        share = wi / (wi + wj)
        if shock != 0.0 and wi > 0.0:  # exp(0) = 1: skip the exponential where it is off (simulation)
            share = 1.0 / (1.0 + wj / wi * wp.exp(wp.clamp(shock * (xj[2] - xi[2]), -30.0, 30.0)))
        # never more than the pair's full correction: a lone contact is solved exactly
        weight = wp.min(relaxation / float(wp.max(wp.max(ci, counts_prev[j]), 1)), 1.0) * share
        if dist < contact_dist:
            n_contacts += 1
            penetration = contact_dist - dist
            # non-penetration plus friction on the relative tangential displacement of this substep
            rel = dxi - (xj - x_prev[j])
            corr = normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
            correction += corr * weight
        elif cohesion_pull > 0.0:
            correction -= normal * (wp.min(cohesion_pull, dist - contact_dist) * weight)
    delta[i] = correction
    counts[i] = n_contacts


@wp.func(module=MODULE)
def _old_penetration(penetration: float, normal: wp.vec3, rel: wp.vec3):
    """How much of a shape contact's penetration already existed at the substep's start (the
    particle's motion relative to the surface, rel, accounts for the rest). Resolving that part must
    not turn into velocity, or overlaps (from SDF interpolation at creases, or spawning) would eject
    particles: it is applied to x_prev as well (Macklin et al. 2014, 4.4, pre-stabilization)."""
    return wp.clamp(penetration + wp.dot(normal, rel), 0.0, penetration)


@wp.func(module=MODULE)
def _sample_sdf(values: wp.array(dtype=float), base: int, nx: int, ny: int, nz: int, origin: wp.vec3,
                voxel: float, p: wp.vec3):
    """Trilinear signed distance and its gradient at p (grid frame); FAR outside the grid."""
    u = (p - origin) / voxel
    if u[0] < 0.0 or u[1] < 0.0 or u[2] < 0.0:
        return wp.vec4(0.0, 0.0, 0.0, FAR)
    if u[0] > float(nx - 1) or u[1] > float(ny - 1) or u[2] > float(nz - 1):
        return wp.vec4(0.0, 0.0, 0.0, FAR)
    i0 = wp.min(int(wp.floor(u[0])), nx - 2)
    j0 = wp.min(int(wp.floor(u[1])), ny - 2)
    k0 = wp.min(int(wp.floor(u[2])), nz - 2)
    fx = u[0] - float(i0)
    fy = u[1] - float(j0)
    fz = u[2] - float(k0)
    sx = ny * nz
    sy = nz
    b = base + i0 * sx + j0 * sy + k0
    c000 = values[b]
    c001 = values[b + 1]
    c010 = values[b + sy]
    c011 = values[b + sy + 1]
    c100 = values[b + sx]
    c101 = values[b + sx + 1]
    c110 = values[b + sx + sy]
    c111 = values[b + sx + sy + 1]
    c00 = c000 + (c001 - c000) * fz
    c01 = c010 + (c011 - c010) * fz
    c10 = c100 + (c101 - c100) * fz
    c11 = c110 + (c111 - c110) * fz
    c0 = c00 + (c01 - c00) * fy
    c1 = c10 + (c11 - c10) * fy
    d = c0 + (c1 - c0) * fx
    gx = c1 - c0
    gy = (c01 - c00) * (1.0 - fx) + (c11 - c10) * fx
    gz = ((c001 - c000) * (1.0 - fy) + (c011 - c010) * fy) * (1.0 - fx) \
        + ((c101 - c100) * (1.0 - fy) + (c111 - c110) * fy) * fx
    return wp.vec4(gx / voxel, gy / voxel, gz / voxel, d)


@wp.func(module=MODULE)
def _terrain_height(heights: wp.array(dtype=float), base: int, nx: int, ny: int, origin: wp.vec2,
                    cell: float, x: float, y: float):
    """Bilinear height and slope (dh/dx, dh/dy) of a heightfield; clamped at the patch border."""
    u = wp.clamp((x - origin[0]) / cell, 0.0, float(nx - 1))
    w = wp.clamp((y - origin[1]) / cell, 0.0, float(ny - 1))
    i0 = wp.min(int(wp.floor(u)), nx - 2)
    j0 = wp.min(int(wp.floor(w)), ny - 2)
    fx = u - float(i0)
    fy = w - float(j0)
    b = base + j0 * nx + i0
    h00 = heights[b]
    h10 = heights[b + 1]
    h01 = heights[b + nx]
    h11 = heights[b + nx + 1]
    h0 = h00 + (h10 - h00) * fx
    h1 = h01 + (h11 - h01) * fx
    height = h0 + (h1 - h0) * fy
    dhdx = ((h10 - h00) * (1.0 - fy) + (h11 - h01) * fy) / cell
    dhdy = (h1 - h0) / cell
    return wp.vec3(dhdx, dhdy, height)


@wp.kernel(module=MODULE)
def _shape_contacts(
        x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
        friction: wp.array(dtype=float), n_per_env: int, radius: float, kinetic_ratio: float, h: float,
        # terrain heightfields, one per environment, common shape
        heights: wp.array(dtype=float), t_nx: int, t_ny: int, t_origin: wp.array(dtype=wp.vec2), t_cell: float,
        # pedestal: an axis-aligned box (the same in every environment)
        ped_center: wp.vec3, ped_half: wp.vec3,
        # the tool, kinematic over the substep: pose at the end of the substep and its velocity
        # (tool_pos, tool_rot, tool_com are (E * substeps): entry e * substeps + sub)
        tool_active: wp.array(dtype=wp.int32), sub: int, substeps: int, tool_pos: wp.array(dtype=wp.vec3),
        tool_rot: wp.array(dtype=wp.quat), tool_lin_vel: wp.array(dtype=wp.vec3),
        tool_ang_vel: wp.array(dtype=wp.vec3), tool_com: wp.array(dtype=wp.vec3),
        sdf: wp.array(dtype=float), s_nx: int, s_ny: int, s_nz: int, s_origin: wp.array(dtype=wp.vec3),
        s_voxel: wp.array(dtype=float),
        # outputs: impulse and angular impulse (about the tool COM) that the particles apply to the tool,
        # and which particles touch it
        tool_impulse: wp.array(dtype=wp.vec3), tool_angular_impulse: wp.array(dtype=wp.vec3),
        touches_tool: wp.array(dtype=wp.int32), dx: wp.array(dtype=wp.vec3), delta: wp.array(dtype=wp.vec3),
        quiet: wp.array(dtype=wp.int32), sleep_path: wp.array(dtype=wp.vec3), iteration: int,
        slow_substeps: wp.array(dtype=wp.int32), record_paths: int, record_from: int):
    """First applies the particle-particle corrections of this iteration (delta), then projects
    each particle out of the shapes (one pass over the particles instead of two), and records where
    it stands (sleep_path). A quiet particle replays its recorded path instead; only the tool is
    tested against it, and one that the tool touches is solved. Paths are recorded only where quiet
    particles are skipped at all (record_paths) and only by a particle that may be quiet in the next
    substep (slow for record_from substeps at this one's start: one more and it sleeps); x_prev is
    written only where a contact moved it (most particles touch no shape). Fewer writes, though on an
    H100 the pass took only 1% less."""
    i = wp.tid()
    touches_tool[i] = 0
    if inv_mass[i] == 0.0:
        return
    e = i // n_per_env
    mu_s = friction[e]
    mu_k = kinetic_ratio * mu_s
    pair_delta = delta[i]
    xi = x[i] + pair_delta
    xp = x_prev[i]
    x_in = xi
    xp_in = xp
    touched = int(0)
    prev_moved = int(0)

    # --- tool (moving): signed distance in the tool frame
    if tool_active[e] != 0:
        k = e * substeps + sub
        q = tool_rot[k]
        p_tool = wp.quat_rotate_inv(q, xi - tool_pos[k])
        s = _sample_sdf(sdf, e * s_nx * s_ny * s_nz, s_nx, s_ny, s_nz, s_origin[e], s_voxel[e], p_tool)
        if s[3] < radius:
            g = wp.vec3(s[0], s[1], s[2])
            g_len = wp.length(g)
            if g_len > 1.0e-6:
                normal = wp.quat_rotate(q, g / g_len)
                penetration = radius - s[3]
                surface_disp = (tool_lin_vel[e] + wp.cross(tool_ang_vel[e], xi - tool_pos[k])) * h
                rel = (xi - xp) - surface_disp
                corr = normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
                old = normal * _old_penetration(penetration, normal, rel)
                xi = xi + corr
                xp = xp + old
                prev_moved = 1
                # the velocity change m (corr - old) / h is the impulse on the particle; the tool gets minus it
                impulse = -(corr - old) / (inv_mass[i] * h)
                contact_point = xi - normal * radius
                touches_tool[i] = 1
                touched = 1
                wp.atomic_add(tool_impulse, e, impulse)
                wp.atomic_add(tool_angular_impulse, e, wp.cross(contact_point - tool_com[k], impulse))
    if quiet[i] != 0 and touched == 0:
        x[i] = xp + sleep_path[iteration * x.shape[0] + i]
        return

    # --- pedestal box
    local = xi - ped_center
    qb = wp.vec3(wp.abs(local[0]), wp.abs(local[1]), wp.abs(local[2])) - ped_half
    outside = wp.vec3(wp.max(qb[0], 0.0), wp.max(qb[1], 0.0), wp.max(qb[2], 0.0))
    box_dist = wp.length(outside) + wp.min(wp.max(qb[0], wp.max(qb[1], qb[2])), 0.0)
    if box_dist < radius:
        if box_dist > 0.0:
            n_local = outside / wp.length(outside)
        else:
            # inside: leave through the nearest face
            n_local = wp.vec3(0.0, 0.0, 1.0)
            if qb[0] >= qb[1] and qb[0] >= qb[2]:
                n_local = wp.vec3(1.0, 0.0, 0.0)
            elif qb[1] >= qb[2]:
                n_local = wp.vec3(0.0, 1.0, 0.0)
        normal = wp.vec3(n_local[0] * wp.sign(local[0]), n_local[1] * wp.sign(local[1]),
                         n_local[2] * wp.sign(local[2]))
        penetration = radius - box_dist
        rel = xi - xp
        xp = xp + normal * _old_penetration(penetration, normal, rel)
        xi = xi + normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
        prev_moved = 1

    # --- terrain heightfield (distance approximated by the vertical gap times the normal's z)
    th = _terrain_height(heights, e * t_nx * t_ny, t_nx, t_ny, t_origin[e], t_cell, xi[0], xi[1])
    normal = wp.normalize(wp.vec3(-th[0], -th[1], 1.0))
    gap = (xi[2] - th[2]) * normal[2]
    if gap < radius:
        penetration = radius - gap
        rel = xi - xp
        xp = xp + normal * _old_penetration(penetration, normal, rel)
        xi = xi + normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
        prev_moved = 1

    # --- the patch is walled: keep particles over their terrain
    lo = t_origin[e]
    x_lo = lo[0] + radius
    x_hi = lo[0] + float(t_nx - 1) * t_cell - radius
    y_lo = lo[1] + radius
    y_hi = lo[1] + float(t_ny - 1) * t_cell - radius
    xi = wp.vec3(wp.clamp(xi[0], x_lo, x_hi), wp.clamp(xi[1], y_lo, y_hi), xi[2])
    x[i] = xi
    if prev_moved != 0:
        x_prev[i] = xp
    # iteration-major: one iteration's writes are contiguous across threads (coalesced), where
    # particle-major ones were 12 bytes at a stride of iterations x 12
    if record_paths != 0:
        if slow_substeps[i] >= record_from:
            sleep_path[iteration * x.shape[0] + i] = xi - xp
    # what changes velocity: the pair corrections (added as computed: rounded into positions near
    # 0.5 m they would lose their pairwise balance) plus the shape's change minus its
    # pre-existing-penetration part
    dx[i] = dx[i] + pair_delta + (xi - x_in) - (xp - xp_in)
