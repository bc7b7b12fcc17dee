"""Per-substep integration of the particles: the prediction step, the velocity update with sleeping,
and the count of fast particles (dust) read from the velocities."""

from __future__ import annotations

import warp as wp

# this file's kernels and functions join the package's one Warp module (see __init__)
MODULE = __package__


@wp.kernel(module=MODULE)
def _predict(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3),
             dx: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float), gravity: wp.array(dtype=wp.vec3),
             n_per_env: int, h: float, max_disp: float):
    i = wp.tid()
    x_prev[i] = x[i]
    dx[i] = wp.vec3()
    if inv_mass[i] == 0.0:
        return
    vi = v[i] + gravity[i // n_per_env] * h
    disp = vi * h
    n = wp.length(disp)
    if n > max_disp:
        disp = disp * (max_disp / n)
        vi = disp / h
    v[i] = vi
    x[i] = x[i] + disp


@wp.kernel(module=MODULE)
def _update_velocities(x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3),
                       v: wp.array(dtype=wp.vec3), dx: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
                       contacts: wp.array(dtype=wp.int32), touches_tool: wp.array(dtype=wp.int32),
                       gravity: wp.array(dtype=wp.vec3), n_per_env: int, h: float, sleep_threshold: float,
                       sleep_substeps: int, slow_substeps: wp.array(dtype=wp.int32), max_speed: float,
                       quiet: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if inv_mass[i] == 0.0:
        v[i] = wp.vec3()
        return
    if quiet[i] != 0 and touches_tool[i] == 0:  # put back, and stays asleep
        x[i] = x_prev[i]
        v[i] = wp.vec3()
        return
    # v = (x - x_prev) / h, but summed from the small corrections instead of subtracting two
    # float32 positions (whose rounding, 6e-8 m at 0.5 m, would be 6e-5 m/s per substep)
    vi = v[i] + dx[i] / h
    speed = wp.length(vi)
    sleep_speed = sleep_threshold * wp.length(gravity[i // n_per_env]) * h
    if speed < sleep_speed and contacts[i] > 0 and touches_tool[i] == 0:
        slow = wp.min(slow_substeps[i] + 1, sleep_substeps)
        slow_substeps[i] = slow
        if slow >= sleep_substeps:
            x[i] = x_prev[i]
            vi = wp.vec3()
    else:
        slow_substeps[i] = 0
        if speed > max_speed:
            vi = vi * (max_speed / speed)
    v[i] = vi



@wp.kernel(module=MODULE)
def _mark_fast(v: wp.array(dtype=wp.vec3), particle_id: wp.array(dtype=wp.int32), envs: wp.array(dtype=wp.int32),
               n_per_env: int, speed2: float, marked: wp.array(dtype=wp.int32), counts: wp.array(dtype=wp.int32)):
    """For the k-th listed environment: counts[2k] its particles faster than sqrt(speed2) now,
    counts[2k + 1] those among them marked for the first time. Marks are by particle index, so they
    follow particles through storage sorts."""
    k, t = wp.tid()
    s = envs[k] * n_per_env + t
    vs = v[s]
    if wp.dot(vs, vs) > speed2:
        wp.atomic_add(counts, 2 * k, 1)
        p = particle_id[s]
        if marked[p] == 0:
            marked[p] = 1
            wp.atomic_add(counts, 2 * k + 1, 1)
