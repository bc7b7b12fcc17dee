"""A scoop's geometry without booleans (_Layout): cross-sections, cutting edge, lip and teeth, mount
placement; and validate(), which checks values and that the layout can be built."""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from regolith_sim.procedural.scoop.params import ScoopParams, _check_values

_R_MIN = 3.0e-4  # smallest corner radius (m): keeps arc samples apart
_ARC_POINTS = 9  # samples per quarter corner arc
_PROFILE_EPS = 0.02  # smoothing of u**e so the profiles have a finite slope at the rim
_EDGE_HALF_ANGLE = math.radians(50.0)  # how far around the front corners the cutting edge reaches


def validate(params: ScoopParams) -> None:
    """Raise ValueError naming the parameter and its valid range for out-of-range values, and
    explaining inconsistent combinations (teeth wider than the mouth, a neck off the back wall...)."""
    _check_values(params)
    _layout(params)  # geometric consistency; raises ValueError


def _smooth_power(u: np.ndarray, exponent: float) -> np.ndarray:
    e = _PROFILE_EPS
    return ((u + e) ** exponent - e ** exponent) / ((1.0 + e) ** exponent - e ** exponent)


def _edge_normals(quads: np.ndarray) -> np.ndarray:
    """Outward unit normals (..., 4, 2) of the edges i -> i+1 of counter-clockwise quads."""
    edge = np.roll(quads, -1, axis=-2) - quads
    normal = np.stack([edge[..., 1], -edge[..., 0]], axis=-1)
    return normal / np.linalg.norm(normal, axis=-1, keepdims=True)


def _inset_quads(quads: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Move each edge i (i -> i+1) of convex ccw quads (S, 4, 2) inward by distances (S, 4)."""
    n = _edge_normals(quads)
    c = np.einsum("sij,sij->si", n, quads) - distances  # edge lines n . p = c
    na, ca = np.roll(n, 1, axis=1), np.roll(c, 1, axis=1)  # vertex i joins edges i-1 and i
    det = na[..., 0] * n[..., 1] - na[..., 1] * n[..., 0]
    x = (ca * n[..., 1] - c * na[..., 1]) / det
    y = (na[..., 0] * c - n[..., 0] * ca) / det
    return np.stack([x, y], axis=-1)


def _corner_angles(cores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Outward-normal angles (S, 4) where each rounded corner starts and ends."""
    n = _edge_normals(cores)
    end = np.arctan2(n[..., 1], n[..., 0])
    start = np.roll(end, 1, axis=-1)
    end = np.where(end < start, end + 2 * np.pi, end)
    return start, end


def _rounded_rings(cores: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Boundaries of core + disc(radius) for cores (S, 4, 2): (S, 4 * _ARC_POINTS, 2), ccw."""
    start, end = _corner_angles(cores)
    u = np.linspace(0.0, 1.0, _ARC_POINTS)
    theta = start[..., None] + (end - start)[..., None] * u  # (S, 4, M)
    normal = np.stack([np.cos(theta), np.sin(theta)], axis=-1)  # (S, 4, M, 2)
    pts = cores[:, :, None, :] + radius[:, None, None, None] * normal
    return pts.reshape(len(cores), -1, 2)


def _fillet_inset(height_above_base: np.ndarray, radius: float) -> np.ndarray:
    """How far a quarter-round fillet of the given radius pulls the wall in at each height."""
    h = np.asarray(height_above_base, dtype=np.float64)
    inset = radius - np.sqrt(np.clip(radius**2 - (radius - h) ** 2, 0.0, None))
    return np.where(h >= radius, 0.0, np.where(h <= 0, radius, inset))


@dataclasses.dataclass(frozen=True)
class EdgeCurve:
    """A cutting edge in the construction frame: ordered from -y to +y."""

    points: np.ndarray  # (K, 3) on the mid-surface of the edge
    normals: np.ndarray  # (K, 3) outward, across the edge's thickness
    directions: np.ndarray  # (K, 3) the way the edge points (out of the mouth)
    arclength: np.ndarray  # (K,)
    thickness: float

    @property
    def length(self) -> float:
        return float(self.arclength[-1])

    def at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Point, normal, direction, tangent at arc positions s (clamped to the curve)."""
        s = np.clip(np.atleast_1d(s), 0.0, self.length)
        p = np.stack([np.interp(s, self.arclength, self.points[:, k]) for k in range(3)], 1)
        n = np.stack([np.interp(s, self.arclength, self.normals[:, k]) for k in range(3)], 1)
        d = np.stack([np.interp(s, self.arclength, self.directions[:, k]) for k in range(3)], 1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        d -= np.einsum("ij,ij->i", d, n)[:, None] * n
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        t = np.cross(d, n)  # along the edge, -y to +y
        return p, n, d, t


@functools.lru_cache(maxsize=16)
def _layout(params: ScoopParams) -> "_Layout":
    """Validated layout, shared by validate() and generate_tool() (params are immutable)."""
    return _Layout(params)


class _Layout:
    """Everything about a scoop that can be computed without booleans; validates as it goes
    (with check=False it only raises where the geometry cannot even be laid out)."""

    def __init__(self, p: ScoopParams, check: bool = True):
        self.p = p
        self.check = check
        t = p.wall_thickness
        self.t = t
        self.abrasion = p.floor_abrasion * t
        self.t_edge = t - self.abrasion
        self.t_base = t * p.base_thickness_ratio
        z_check = np.linspace(0.0, p.depth, 33)
        half = self.half_min(z_check)
        if half.min() < t + 0.003:
            raise ValueError(
                f"a cross-section collapses (half size {half.min():.4f} m at depth "
                f"{z_check[half.argmin()]:.3f} m): the wall profiles (*_linear, *_offset, mouth_opening, "
                f"plan_taper) leave no room for wall_thickness={t}")
        base_half = float(half[0])
        self.r_base_out = float(min(max((1.0 - p.vertex_crease) * 0.85 * min(base_half, p.depth / 2), t),
                                    0.85 * base_half))
        self.r_base_in = max(self.r_base_out - t, _R_MIN)
        if self.t_base + self.r_base_in >= 0.6 * p.depth:
            raise ValueError("depth is too small for the base thickness (base_thickness_ratio) and fillet")
        self.outer_z = self._stations(0.0, self.r_base_out, p.depth)
        inner_z = self._stations(self.t_base, self.r_base_in, p.depth)
        inner_z[-1] = p.depth - 2.5e-4  # off the outer rim plane: no coplanar faces in the boolean
        self.inner_z = np.append(inner_z, p.depth + 0.02 + p.lip_length + p.tooth_length)
        self.outer_rings = self.outer_ring(self.outer_z)
        self.inner_rings = self.inner_ring(np.minimum(self.inner_z, p.depth))
        self.inner_rings[:, :, 2] = self.inner_z[:, None]  # the last ring extends the cavity past the rim
        # Cutting-edge hinge of the rim tilt: the front outer face at the rim.
        self.x_hinge = float(self.nominal(np.array([p.depth]))[1][0] - self.abrasion)
        self.tan_tilt = math.tan(p.mouth_tilt)
        back_rim = float(self.rim_z(self.nominal(np.array([p.depth]))[0][0]))
        self._require(back_rim > self.t_base + self.r_base_in + 0.02,
                      f"mouth_tilt={p.mouth_tilt} cuts the back wall away (back rim at z={back_rim:.3f} m)")
        self.rim_edge = self._rim_edge()
        self.lip_sections, self.tip_edge = self._lip() if p.has_lip else (None, None)
        self.cutting_edge = self.tip_edge if p.has_lip else self.rim_edge
        self.teeth = self._teeth() if p.has_teeth else []
        self._mount()

    def _require(self, condition: bool, message: str) -> None:
        if self.check and not condition:
            raise ValueError(message)

    # -- cross-sections ------------------------------------------------------------------------
    def nominal(self, z: np.ndarray):
        """Outer box of the cross-sections at depths z: x_back, x_front, y_half_back, y_half_front."""
        p = self.p
        s = np.clip(np.asarray(z, dtype=np.float64) / p.depth, 0.0, 1.0)
        u = 1.0 - s
        flare = 1.0 + (p.mouth_opening - 1.0) * s
        hh, hw = p.height / 2, p.width / 2
        x_f = flare * hh + p.front_linear * hh * _smooth_power(u, p.front_exponent) + p.front_offset
        x_b = -(flare * hh + p.back_linear * hh * _smooth_power(u, p.back_exponent) + p.back_offset)
        y = flare * hw + p.side_linear * hw * _smooth_power(u, p.side_exponent)
        taper = p.side_direction * p.plan_taper
        return x_b, x_f, y * (1.0 - taper / 2), y * (1.0 + taper / 2)

    def half_min(self, z: np.ndarray) -> np.ndarray:
        """Smallest half size of the (abraded) outer cross-section at depths z."""
        x_b, x_f, y_b, y_f = self.nominal(z)
        return np.minimum((x_f - self.abrasion - x_b) / 2, np.minimum(y_b, y_f))

    def edge_radius_out(self, z: np.ndarray) -> np.ndarray:
        """Outer radius of the wall-to-wall edges; the inner one is exactly wall_thickness less."""
        return np.maximum((1.0 - self.p.edge_crease) * 0.8 * self.half_min(z), self.t + _R_MIN)

    def quads(self, z: np.ndarray) -> np.ndarray:
        x_b, x_f, y_b, y_f = self.nominal(z)
        c = -self.p.side_offset  # +y of the flange is -y of the construction frame
        return np.stack([np.stack([x_b, c - y_b], -1), np.stack([x_f, c - y_f], -1),
                         np.stack([x_f, c + y_f], -1), np.stack([x_b, c + y_b], -1)], axis=1)

    def _cores(self, quads: np.ndarray, inset: np.ndarray) -> np.ndarray:
        cores = _inset_quads(quads, inset)
        e0, e1 = cores[:, 1] - cores[:, 0], cores[:, 2] - cores[:, 1]
        turn = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
        size = np.minimum(np.linalg.norm(e0, axis=1), np.linalg.norm(e1, axis=1))
        if np.any(turn <= 0) or np.any(size < 1e-3):
            raise ValueError("a cross-section collapses: the wall profiles (*_linear, *_offset, "
                             "mouth_opening) make the scoop too thin somewhere")
        return cores

    def outer_ring(self, z: np.ndarray) -> np.ndarray:
        """Outer surface rings (S, P, 3) at depths z."""
        z = np.atleast_1d(np.asarray(z, dtype=np.float64))
        delta = _fillet_inset(z, self.r_base_out)
        r = self.edge_radius_out(z)
        inset = np.array([0.0, self.abrasion, 0.0, 0.0]) + np.maximum(r, delta)[:, None]
        pts = _rounded_rings(self._cores(self.quads(z), inset), np.maximum(r - delta, _R_MIN))
        return np.concatenate([pts, np.broadcast_to(z[:, None, None], (*pts.shape[:2], 1))], axis=2)

    def inner_ring(self, z: np.ndarray) -> np.ndarray:
        """Cavity surface rings (S, P, 3) at depths z: the outer ones offset by the wall thickness."""
        z = np.atleast_1d(np.asarray(z, dtype=np.float64))
        delta = _fillet_inset(z - self.t_base, self.r_base_in)
        r = self.edge_radius_out(z) - self.t
        inset = self.t + np.maximum(r, delta)[:, None] * np.ones(4)
        pts = _rounded_rings(self._cores(self.quads(z), inset), np.maximum(r - delta, _R_MIN))
        return np.concatenate([pts, np.broadcast_to(z[:, None, None], (*pts.shape[:2], 1))], axis=2)

    @staticmethod
    def _stations(z0: float, fillet: float, depth: float) -> np.ndarray:
        n_fillet = int(np.clip(math.ceil(fillet / 0.004), 2, 8))
        phi = np.linspace(0.0, np.pi / 2, n_fillet + 1)
        z_fillet = z0 + fillet * (1.0 - np.cos(phi))
        q = np.linspace(0.0, 1.0, 17)[1:]
        z_wall = z_fillet[-1] + (depth - z_fillet[-1]) * (1.0 - (1.0 - q) ** 1.6)  # denser at the rim
        return np.concatenate([z_fillet, z_wall])

    def rim_z(self, x: np.ndarray) -> np.ndarray:
        """Height of the rim above x: the tilt plane passes 0.5 mm above the cutting edge (so it
        never grazes an existing edge) and is capped by the untilted rim."""
        return np.minimum(self.p.depth, self.p.depth + 5e-4 - self.tan_tilt * (self.x_hinge - np.asarray(x)))

    # -- cutting edge, lip and teeth -------------------------------------------------------------
    def _rim_edge(self) -> EdgeCurve:
        """Mid-surface of the front wall along the rim, around the front corners."""
        z = np.array([self.p.depth])
        r_in = float(self.edge_radius_out(z)[0] - self.t)
        core = self._cores(self.quads(z), np.full((1, 4), self.t + r_in))[0]
        radius = r_in + self.t_edge / 2
        start, end = _corner_angles(core[None])
        (s1, e1), (s2, e2) = (start[0, 1], end[0, 1]), (start[0, 2], end[0, 2])
        right = np.linspace(max(s1, e1 - _EDGE_HALF_ANGLE), e1, 7)
        left = np.linspace(s2, min(e2, s2 + _EDGE_HALF_ANGLE), 7)
        n_front = np.array([np.cos(e1), np.sin(e1)])
        straight_len = np.linalg.norm(core[2] - core[1])
        n_straight = max(int(math.ceil(straight_len / 0.003)), 1)
        seg = np.linspace(0.0, 1.0, n_straight + 1)[1:-1]
        pts = np.concatenate([
            core[1] + radius * np.stack([np.cos(right), np.sin(right)], 1),
            core[1] + radius * n_front + seg[:, None] * (core[2] - core[1]),
            core[2] + radius * np.stack([np.cos(left), np.sin(left)], 1)])
        nrm = np.concatenate([np.stack([np.cos(right), np.sin(right)], 1),
                              np.repeat(n_front[None], len(seg), 0),
                              np.stack([np.cos(left), np.sin(left)], 1)])
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        pts, nrm = pts[keep], nrm[keep]
        points = np.column_stack([pts, self.rim_z(pts[:, 0])])
        normals = np.column_stack([nrm, np.zeros(len(nrm))])
        directions = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
        arclength = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
        return EdgeCurve(points, normals, directions, arclength, self.t_edge)

    def cutting_edge_length(self) -> float:
        return self.cutting_edge.length

    def _lip(self) -> tuple[np.ndarray, EdgeCurve]:
        p, edge = self.p, self.rim_edge
        center = edge.length / 2
        half = p.lip_width * edge.length / 2
        s = np.linspace(center - half, center + half, 25)
        base, n, _, _ = edge.at(s)
        tip_base, tip_n, _, _ = edge.at(center + (s - center) * p.lip_taper)
        up = np.array([0.0, 0.0, 1.0])
        ca, sa = math.cos(p.lip_angle), math.sin(p.lip_angle)
        direction = ca * up - sa * tip_n  # negative lip_angle: outward
        tip_normal = ca * tip_n + sa * up
        tip = tip_base + p.lip_length * direction
        t_base = 0.9 * self.t_edge  # strictly inside the wall: no coplanar faces in the union
        t_tip = max(self.t_edge * p.lip_tip_thickness, 4 * _R_MIN)
        overlap = max(t_base, 0.003)
        sections = np.stack([base + 0.5 * t_base * n - overlap * up, base - 0.5 * t_base * n - overlap * up,
                             base + 0.5 * t_base * n, base - 0.5 * t_base * n,
                             tip + 0.5 * t_tip * tip_normal, tip - 0.5 * t_tip * tip_normal], axis=1)
        arclength = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tip, axis=0), axis=1))])
        return sections, EdgeCurve(tip, tip_normal, direction, arclength, t_tip)

    def _teeth(self) -> list[dict]:
        p, edge = self.p, self.cutting_edge
        span = p.tooth_span * edge.length
        pitch = span / p.tooth_count
        self._require(p.tooth_width <= 0.92 * pitch,
                      f"teeth wider than the mouth: {p.tooth_count} teeth of tooth_width={p.tooth_width} m "
                      f"need {p.tooth_count * p.tooth_width / 0.92:.4f} m but the cutting edge offers "
                      f"tooth_span * length = {span:.4f} m")
        s = edge.length / 2 - span / 2 + pitch * (np.arange(p.tooth_count) + 0.5)
        center, n, d, tangent = edge.at(s)
        cb, sb = math.cos(p.tooth_angle), math.sin(p.tooth_angle)
        d_tooth = cb * d - sb * n
        n_tooth = cb * n + sb * d
        h_base = edge.thickness + p.tooth_thickness
        h_tip = max(h_base * (1.0 - p.tooth_tip_thinning), 4 * _R_MIN)
        w_tip = max(p.tooth_width / p.tooth_taper, 4 * _R_MIN)
        signs = np.array([(-0.5, -0.5), (-0.5, 0.5), (0.5, -0.5), (0.5, 0.5)])
        teeth = []
        for i in range(p.tooth_count):
            ends = ((-p.tooth_inset, p.tooth_width, h_base), (p.tooth_length, w_tip, h_tip))  # base, tip
            corners = [center[i] + along * d_tooth[i] + sw * w * tangent[i] + sh * h * n_tooth[i]
                       for along, w, h in ends for sw, sh in signs]
            teeth.append({"points": np.array(corners), "center": center[i], "direction": d_tooth[i]})
        return teeth

    # -- mount -------------------------------------------------------------------------------
    def _mount_z_range(self) -> tuple[float, float]:
        z_lo = self.t_base + 0.3 * self.r_base_in
        z_hi = float(self.rim_z(self.nominal(np.array([self.p.depth]))[0][0])) - 0.002
        return z_lo, z_hi

    def _neck_radius(self) -> float:
        p = self.p
        _, _, y_b, _ = self.nominal(np.linspace(0.0, p.depth, 24))
        half_width_in = float(y_b.min()) - self.t - 0.001 - abs(p.side_offset)
        z_lo, z_hi = self._mount_z_range()
        return float(min(p.neck_radius_ratio * p.mount_radius, 0.8 * half_width_in, 0.45 * (z_hi - z_lo)))

    def z_mount(self, offset: float | None = None) -> float:
        """Depth of the neck's center on the back wall."""
        z_lo, z_hi = self._mount_z_range()
        return 0.5 * (z_lo + z_hi) - (self.p.mount_offset_x if offset is None else offset)

    def mount_offset_range(self) -> tuple[float, float]:
        """mount_offset_x values that keep the neck's footprint on the back wall."""
        z_lo, z_hi = self._mount_z_range()
        half = 0.5 * (z_hi - z_lo) - self._neck_radius()
        return -half, half

    def flange_from_construction(self, angle: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Rotation and translation taking construction-frame points to the flange frame: the
        body's point closest to the flange sits mount_standoff below the plate (at zero angle)."""
        p = self.p
        attach = np.array([float(self.outer_rings[:, :, 0].min()), 0.0, self.z_mount()])
        swap = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
        phi = p.mount_angle if angle is None else angle
        pitch = np.array([[math.cos(phi), 0.0, math.sin(phi)], [0.0, 1.0, 0.0],
                          [-math.sin(phi), 0.0, math.cos(phi)]])
        rotation = pitch @ swap
        translation = np.array([0.0, 0.0, p.mount_plate_thickness + p.mount_standoff]) - rotation @ attach
        return rotation, translation

    def _body_points(self) -> np.ndarray:
        pts = [self.outer_rings.reshape(-1, 3)]
        if self.lip_sections is not None:
            pts.append(self.lip_sections.reshape(-1, 3))
        pts += [tooth["points"] for tooth in self.teeth]
        return np.concatenate(pts)

    def mount_angle_range(self, margin: float = 0.0005) -> tuple[float, float]:
        """mount_angle values (on a 0.005 rad grid around 0) keeping the body below the mount plate."""
        pts = self._body_points()
        grid = np.round(np.arange(-70, 71) * 0.005, 6)
        z = np.stack([(pts @ rot.T + tr)[:, 2].min() for rot, tr in map(self.flange_from_construction, grid)])
        ok = z >= self.p.mount_plate_thickness + margin
        zero = 70
        if not ok[zero]:
            return 0.0, 0.0
        lo = hi = zero
        while lo > 0 and ok[lo - 1]:
            lo -= 1
        while hi < len(grid) - 1 and ok[hi + 1]:
            hi += 1
        return float(grid[lo]), float(grid[hi])

    def _mount(self) -> None:
        p = self.p
        self.neck_radius = self._neck_radius()
        self._require(self.neck_radius > 0.005,
                      f"the back wall is too small for a neck (radius {self.neck_radius:.4f} m); "
                      "raise width or depth, or lower side_offset")
        lo, hi = self.mount_offset_range()
        self._require(lo <= p.mount_offset_x <= hi,
                      f"mount_offset_x={p.mount_offset_x} puts the neck off the back wall: valid range "
                      f"for this body is [{lo:.4f}, {hi:.4f}]")
        self.neck_z = self.z_mount()
        rotation, translation = self.flange_from_construction()
        body_z = (self._body_points() @ rotation.T + translation)[:, 2]
        self._require(body_z.min() >= p.mount_plate_thickness,
                      f"mount_angle={p.mount_angle} with mount_standoff={p.mount_standoff}: the body would "
                      f"reach z={body_z.min():.4f} m, behind the mount plate (z < {p.mount_plate_thickness})")
        # The neck reaches through the back wall wherever its footprint is: as deep as the inner
        # back surface goes under it (the cavity is subtracted again afterwards).
        r = max(self.neck_radius, 1e-3)
        offsets = np.linspace(-r, r, 7)
        rings = self.inner_ring(np.clip(self.neck_z + offsets, 0.0, p.depth))[:, :, :2]
        x_end = -np.inf
        for dz, ring in zip(offsets, rings):
            for y in offsets[offsets**2 + dz**2 <= r * r * 1.0001]:
                x_end = max(x_end, _ring_min_x_at_y(ring, y))
        self._require(np.isfinite(x_end), "the neck footprint leaves the back wall")
        self.neck_end_x = float(x_end) + 0.0005


def _ring_min_x_at_y(ring: np.ndarray, y: float) -> float:
    """Smallest x where the horizontal line at y crosses a closed convex polygon (-inf: no hit)."""
    a, b = ring, np.roll(ring, -1, axis=0)
    lo, hi = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
    hit = (lo <= y) & (y <= hi) & (hi > lo)
    if not hit.any():
        return -np.inf
    t = (y - a[hit, 1]) / (b[hit, 1] - a[hit, 1])
    x = a[hit, 0] + t * (b[hit, 0] - a[hit, 0])
    return float(x.min())

