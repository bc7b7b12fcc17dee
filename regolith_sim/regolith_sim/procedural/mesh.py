"""Triangle-mesh helpers for the procedural tools: building closed meshes, CSG through manifold3d,
mass properties by the divergence theorem, exact signed distance and a narrow-band SDF grid.

Everything here works on plain arrays: vertices (V, 3) float64 in meters and faces (F, 3) int,
counter-clockwise seen from outside (outward normals by the right-hand rule).

trimesh (5.2.4) does the mesh checks. What stays here is what trimesh does not do or does not do
alike: lofting, sliver and short-edge cleanup, the generalized winding number, the exact pruned
distance query and the SDF grid; and the mass properties, closest points and distances, whose
results feed the simulation (tool mass, inertia and SDF) and would change in the last bits with
trimesh's (volumes differ by ~1e-16 relative), trimesh's closest_point being also 2x slower.
"""

from __future__ import annotations

import dataclasses

import manifold3d
import numpy as np
from scipy import ndimage, spatial

# ----------------------------------------------------------------------------------------------
# Closed meshes and manifold3d


def loft(rings: np.ndarray, cap_start: bool = True, cap_end: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Closed tube through rings (S, P, 3); each ring counter-clockwise seen from its +z side.

    Consecutive rings are joined by quads on matching indices; open ends are closed by a fan
    around the ring centroid. Rings must lie on planes of increasing z for the normals to point
    outward (the caller's geometry guarantees it).
    """
    n_st, n_pt, _ = rings.shape
    verts = [rings.reshape(-1, 3)]
    i = np.arange(n_pt)
    j = (i + 1) % n_pt
    faces = []
    for s in range(n_st - 1):
        a, b = s * n_pt + i, s * n_pt + j
        c, d = (s + 1) * n_pt + j, (s + 1) * n_pt + i
        faces.append(np.stack([a, b, c], 1))
        faces.append(np.stack([a, c, d], 1))
    next_index = n_st * n_pt
    if cap_start:
        verts.append(rings[0].mean(axis=0, keepdims=True))
        faces.append(np.stack([np.full(n_pt, next_index), j, i], 1))
        next_index += 1
    if cap_end:
        verts.append(rings[-1].mean(axis=0, keepdims=True))
        base = (n_st - 1) * n_pt
        faces.append(np.stack([np.full(n_pt, next_index), base + i, base + j], 1))
    return np.concatenate(verts), np.concatenate(faces).astype(np.int64)


def to_manifold(vertices: np.ndarray, faces: np.ndarray) -> manifold3d.Manifold:
    # manifold3d wants writable, contiguous arrays (tool arrays are read-only): copy.
    mesh = manifold3d.Mesh64(vert_properties=np.array(vertices, dtype=np.float64, order="C"),
                             tri_verts=np.array(faces, dtype=np.uint64, order="C"))
    solid = manifold3d.Manifold(mesh)
    if solid.status() != manifold3d.Error.NoError:
        raise RuntimeError(f"mesh is not a closed oriented 2-manifold: {solid.status()}")
    return solid


def from_manifold(solid: manifold3d.Manifold) -> tuple[np.ndarray, np.ndarray]:
    mesh = solid.to_mesh64()
    vertices = np.asarray(mesh.vert_properties, dtype=np.float64)[:, :3].copy()
    faces = np.asarray(mesh.tri_verts, dtype=np.int64).copy()
    return vertices, faces


def _altitudes(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest altitude of each triangle and the index k of its longest edge (v_k -> v_k+1)."""
    tri = vertices[faces]
    edge = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    longest = edge.argmax(axis=1)
    return area2 / np.maximum(edge.max(axis=1), 1e-300), longest


def remove_slivers(vertices: np.ndarray, faces: np.ndarray, min_altitude: float = 1e-7,
                   max_passes: int = 20) -> np.ndarray:
    """Flip the longest edge of sliver triangles (a vertex almost on the opposite edge, as mesh
    booleans leave behind) into well-shaped pairs. The surface moves by less than min_altitude;
    topology and orientation are kept. Returns the new faces."""
    faces = faces.copy()
    for _ in range(max_passes):
        alt, longest = _altitudes(vertices, faces)
        bad = np.nonzero(alt < min_altitude)[0]
        if not len(bad):
            break
        edge_face = {(int(u), int(v)): f for f, tri in enumerate(faces) for u, v in
                     ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0]))}
        touched = set()
        flipped = 0
        for f in bad[np.argsort(alt[bad])]:
            if f in touched:
                continue
            k = longest[f]
            a, b, c = int(faces[f, k]), int(faces[f, (k + 1) % 3]), int(faces[f, (k + 2) % 3])
            g = edge_face.get((b, a))
            if g is None or g in touched:
                continue
            d = next(int(x) for x in faces[g] if x != a and x != b)
            if (c, d) in edge_face or (d, c) in edge_face or c == d:
                continue  # the new edge exists already: flipping would break the manifold
            new = np.array([[c, a, d], [c, d, b]])
            new_alt, _ = _altitudes(vertices, new)
            old_normal = np.cross(vertices[a] - vertices[b], vertices[d] - vertices[b])
            corner = vertices[new[:, 0]]
            new_normals = np.cross(vertices[new[:, 1]] - corner, vertices[new[:, 2]] - corner)
            if new_alt.min() <= alt[f] or np.any(new_normals @ old_normal <= 0):
                continue  # no improvement, or it would fold the surface
            faces[f], faces[g] = new
            touched.update((f, g))
            flipped += 1
        if not flipped:
            break
    return faces


def collapse_short_edges(vertices: np.ndarray, faces: np.ndarray, min_length: float = 5e-6,
                         max_passes: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Merge the end points of edges shorter than min_length (near-duplicate vertices that mesh
    booleans leave behind) where that keeps the mesh a 2-manifold (the link condition)."""
    vertices, faces = vertices.copy(), faces.copy()
    alive = np.ones(len(faces), dtype=bool)
    for _ in range(max_passes):
        live = faces[alive]
        edges = np.concatenate([live[:, [0, 1]], live[:, [1, 2]], live[:, [2, 0]]])
        length = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)
        short = edges[(length < min_length) & (edges[:, 0] < edges[:, 1])]
        if not len(short):
            break
        index = np.nonzero(alive)[0]
        vert_faces: dict[int, set] = {}
        for f in index:
            for v in faces[f]:
                vert_faces.setdefault(int(v), set()).add(int(f))
        changed = False
        for u, v in short:
            u, v = int(u), int(v)
            if u not in vert_faces or v not in vert_faces:
                continue
            shared = vert_faces[u] & vert_faces[v]
            if len(shared) != 2:
                continue
            opposite = {int(x) for f in shared for x in faces[f] if x != u and x != v}
            ring_u = {int(x) for f in vert_faces[u] for x in faces[f]} - {u}
            ring_v = {int(x) for f in vert_faces[v] for x in faces[f]} - {v}
            if ring_u & ring_v != opposite:
                continue  # collapsing would pinch the surface
            for f in shared:
                alive[f] = False
            for f in vert_faces[v] - shared:
                faces[f][faces[f] == v] = u
                vert_faces[u].add(f)
            vert_faces[u] -= shared
            for w in opposite:
                vert_faces[w] -= shared
            del vert_faces[v]
            vertices[u] = 0.5 * (vertices[u] + vertices[v])
            changed = True
        if not changed:
            break
    faces = faces[alive]
    used, inverse = np.unique(faces, return_inverse=True)
    return vertices[used], inverse.reshape(faces.shape)


def clean_mesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Remove near-duplicate vertices and sliver triangles left by the booleans."""
    vertices, faces = collapse_short_edges(vertices, faces)
    return vertices, remove_slivers(vertices, faces)


def hull(points: np.ndarray) -> manifold3d.Manifold:
    return manifold3d.Manifold.hull_points(np.ascontiguousarray(points, dtype=np.float64))


def union_all(solids: list[manifold3d.Manifold]) -> manifold3d.Manifold:
    solids = [s for s in solids if not s.is_empty()]
    if not solids:
        return manifold3d.Manifold()
    return manifold3d.Manifold.batch_boolean(solids, manifold3d.OpType.Add)


def swept_hulls(sections: np.ndarray) -> manifold3d.Manifold:
    """Union of convex hulls of consecutive cross-sections (S, K, 3): a robust sweep along a curve
    (each piece is convex, so no self-intersecting input ever reaches the booleans)."""
    return union_all([hull(np.concatenate([sections[s], sections[s + 1]]))
                      for s in range(len(sections) - 1)])


def transform_matrix(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """3x4 affine matrix [R | t] as manifold3d takes it (p' = R p + t)."""
    return np.ascontiguousarray(np.hstack([rotation, np.reshape(translation, (3, 1))]), dtype=np.float64)


# ----------------------------------------------------------------------------------------------
# Checks


@dataclasses.dataclass(frozen=True)
class MeshCheck:
    watertight: bool  # every edge shared by exactly two faces
    consistently_oriented: bool  # each shared edge used once in each direction
    min_face_area: float  # m^2
    signed_volume: float  # m^3, > 0 for outward (counter-clockwise) faces
    n_components: int


def check_mesh(vertices: np.ndarray, faces: np.ndarray) -> MeshCheck:
    """Closedness, orientation, smallest face, signed volume and pieces of a mesh, by trimesh."""
    import trimesh  # only checks need it: the simulation's import of the tool library stays light

    m = trimesh.Trimesh(vertices, faces, process=False, validate=False)
    watertight = bool(m.is_watertight)
    # components among the vertices that faces use (trimesh's body_count counts loose ones too)
    pieces = trimesh.graph.connected_components(m.edges, nodes=np.unique(faces))
    return MeshCheck(watertight, watertight and bool(m.is_winding_consistent), float(m.area_faces.min()),
                     float(m.volume), len(pieces))


# ----------------------------------------------------------------------------------------------
# Mass properties


@dataclasses.dataclass(frozen=True)
class MassProperties:
    volume: float  # m^3
    mass: float  # kg
    center_of_mass: np.ndarray  # (3,) m
    inertia: np.ndarray  # (3, 3) kg m^2 about the center of mass


# Second moments of the canonical tetrahedron (0, e1, e2, e3) with unit density.
_CANONICAL_COVARIANCE = np.array([[2.0, 1.0, 1.0], [1.0, 2.0, 1.0], [1.0, 1.0, 2.0]]) / 120.0


def mass_properties(vertices: np.ndarray, faces: np.ndarray, density: float) -> MassProperties:
    """Exact mass properties of a closed, outward-oriented mesh of uniform density.

    Divergence theorem: the solid is the signed sum of tetrahedra (reference point, triangle). The
    reference is the vertex mean, which keeps the sums well conditioned far from the origin.
    """
    reference = vertices.mean(axis=0)
    tri = vertices[faces] - reference  # (F, 3 vertices, 3 coords)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6 x signed tetra volume
    volume = det.sum() / 6.0
    first_moment = (det[:, None] * (a + b + c)).sum(axis=0) / 24.0
    centroid = first_moment / volume
    # Covariance C = sum det * A C0 A^T with A = [a b c] (columns): the second moment tensor.
    basis = np.stack([a, b, c], axis=2)  # (F, 3, 3), columns a, b, c
    covariance = np.einsum("f,fij,jk,flk->il", det, basis, _CANONICAL_COVARIANCE, basis)
    covariance_com = covariance - volume * np.outer(centroid, centroid)
    inertia = density * (np.trace(covariance_com) * np.eye(3) - covariance_com)
    return MassProperties(volume=float(volume), mass=float(density * volume),
                          center_of_mass=centroid + reference, inertia=0.5 * (inertia + inertia.T))


# ----------------------------------------------------------------------------------------------
# Exact distance and inside/outside


def _region_weights(d1, d2, ab_ab, ab_ac, ac_ac) -> tuple[np.ndarray, np.ndarray]:
    """Weights of b and c of the closest point on triangles (a, b, c) (Ericson's Voronoi regions),
    from d1 = ab.ap, d2 = ac.ap and the edges' dot products; every argument is (N,)."""
    # With bp = ap - ab and cp = ap - ac the remaining dot products need no more (N, 3) work.
    d3, d4 = d1 - ab_ab, d2 - ab_ac
    d5, d6 = d1 - ab_ac, d2 - ac_ac
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ab, t_ac = d1 / (d1 - d3), d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        denom = 1.0 / (va + vb + vc)
    conditions = [
        (d1 <= 0) & (d2 <= 0),  # vertex a
        (d3 >= 0) & (d4 <= d3),  # vertex b
        (vc <= 0) & (d1 >= 0) & (d3 <= 0),  # edge ab
        (d6 >= 0) & (d5 <= d6),  # vertex c
        (vb <= 0) & (d2 >= 0) & (d6 <= 0),  # edge ac
        (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0),  # edge bc
    ]  # else: the interior
    zero, one = np.zeros_like(d1), np.ones_like(d1)
    weight_b = np.select(conditions, [zero, one, t_ab, zero, zero, 1.0 - t_bc], vb * denom)
    weight_c = np.select(conditions, [zero, zero, zero, one, t_ac, t_bc], vc * denom)
    return weight_b, weight_c


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest point of each triangle (a, b, c) to each point p (all (N, 3))."""
    ab, ac, ap = b - a, c - a, p - a
    dot = lambda u, v: np.einsum("ij,ij->i", u, v)  # noqa: E731
    weight_b, weight_c = _region_weights(dot(ab, ap), dot(ac, ap), dot(ab, ab), dot(ab, ac), dot(ac, ac))
    return a + ab * weight_b[:, None] + ac * weight_c[:, None]


def winding_number(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                   chunk: int = 400_000) -> np.ndarray:
    """Generalized winding number (solid angle sum / 4 pi): 1 inside, 0 outside a closed mesh."""
    points = np.atleast_2d(points)
    out = np.zeros(len(points))
    tri = vertices[faces]
    step = max(1, chunk // max(len(faces), 1))
    for s in range(0, len(points), step):
        p = points[s:s + step, None, :]
        a, b, c = tri[None, :, 0] - p, tri[None, :, 1] - p, tri[None, :, 2] - p
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        numerator = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        denominator = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc
                       + np.einsum("pfi,pfi->pf", a, c) * lb + np.einsum("pfi,pfi->pf", b, c) * la)
        out[s:s + step] = (2.0 * np.arctan2(numerator, denominator)).sum(axis=1) / (4.0 * np.pi)
    return out


def subdivide_long_edges(vertices: np.ndarray, faces: np.ndarray, max_edge: float) -> np.ndarray:
    """Triangle soup (T, 3, 3) covering the same surface with every edge <= max_edge (for distance
    queries only: bounding spheres of small triangles prune well)."""
    tri = vertices[faces]
    out = []
    while len(tri):
        edge_len = np.linalg.norm(tri[:, [1, 2, 0]] - tri, axis=2)  # edges 01, 12, 20
        longest = edge_len.max(axis=1)
        small = longest <= max_edge
        out.append(tri[small])
        big = tri[~small]
        if not len(big):
            break
        # Split at the midpoint of the longest edge.
        k = edge_len[~small].argmax(axis=1)
        rows = np.arange(len(big))
        p0 = big[rows, k]
        p1 = big[rows, (k + 1) % 3]
        p2 = big[rows, (k + 2) % 3]
        mid = 0.5 * (p0 + p1)
        tri = np.concatenate([np.stack([p0, mid, p2], 1), np.stack([mid, p1, p2], 1)])
    return np.concatenate(out)


def unsigned_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
                      max_edge: float = 0.004) -> np.ndarray:
    """Exact distance from points (N, 3) to the surface of a triangle mesh.

    Triangles are split until every edge is <= max_edge, so each fits in a small bounding sphere
    (radius <= r_max). The k nearest centroids are evaluated exactly; a point is done once its
    k-th centroid lies farther than best + r_max (no other triangle can be closer), otherwise k
    grows fourfold.
    """
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    tri = subdivide_long_edges(vertices, faces, max_edge)
    centroid = tri.mean(axis=1)
    r_max = float(np.linalg.norm(tri - centroid[:, None], axis=2).max())
    tree = spatial.cKDTree(centroid)
    out = np.full(len(points), np.inf)
    todo = np.arange(len(points))
    k = 16
    while len(todo):
        k = min(k, len(tri))
        centroid_dist, nearest = tree.query(points[todo], k=k)
        centroid_dist, nearest = centroid_dist.reshape(len(todo), k), nearest.reshape(len(todo), k)
        q = np.repeat(points[todo], k, axis=0)
        t = tri[nearest.ravel()]
        d = np.linalg.norm(q - closest_points_on_triangles(q, t[:, 0], t[:, 1], t[:, 2]), axis=1)
        out[todo] = np.minimum(out[todo], d.reshape(len(todo), k).min(axis=1))
        if k == len(tri):
            break
        todo = todo[centroid_dist[:, -1] - r_max < out[todo]]
        k *= 4
    return out


def signed_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact signed distance (negative inside) of points to a closed mesh (m)."""
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    unsigned = unsigned_distance(points, vertices, faces)
    inside = winding_number(points, vertices, faces) > 0.5
    return np.where(inside, -unsigned, unsigned)


def _distances_to_triangles(ap: np.ndarray, ab: np.ndarray, ac: np.ndarray, ab_ab: np.ndarray,
                            ab_ac: np.ndarray, ac_ac: np.ndarray) -> np.ndarray:
    """|p - closest point| from p - a and per-triangle edge data gathered by the caller."""
    weight_b, weight_c = _region_weights(np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap),
                                         ab_ab, ab_ac, ac_ac)
    return np.linalg.norm(ap - ab * weight_b[:, None] - ac * weight_c[:, None], axis=1)


def band_distances(tri: np.ndarray, origin: np.ndarray, h: float, shape: tuple[int, int, int],
                   radius: float, chunk: int = 1_000_000) -> tuple[np.ndarray, np.ndarray]:
    """Exact distances to the mesh of every grid point within radius of it.

    Each triangle visits the grid points of its bounding box grown by radius (a plane-distance test
    discards most before the exact point-triangle distance). Returns the flat grid indices and
    their distances; a point within radius of the surface is within radius of its closest triangle,
    so no point of the band is missed.
    """
    nx, ny, nz = shape
    lo = np.maximum(np.ceil((tri.min(axis=1) - radius - origin) / h), 0).astype(np.int64)
    hi = np.minimum(np.floor((tri.max(axis=1) + radius - origin) / h), np.array(shape) - 1).astype(np.int64)
    dims = np.maximum(hi - lo + 1, 0)
    counts = dims.prod(axis=1)
    # Per-triangle data, in grid units relative to the origin (small, well-conditioned numbers).
    a = (tri[:, 0] - origin) / h
    ab = (tri[:, 1] - tri[:, 0]) / h
    ac = (tri[:, 2] - tri[:, 0]) / h
    normal = np.cross(ab, ac)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    ab_ab, ab_ac, ac_ac = (np.einsum("ij,ij->i", u, v) for u, v in ((ab, ab), (ab, ac), (ac, ac)))
    r = radius / h
    index_parts, dist_parts = [], []
    group = np.cumsum(counts) // chunk  # consecutive triangles with about `chunk` points each
    for sel in np.split(np.arange(len(tri)), np.nonzero(np.diff(group))[0] + 1):
        if not len(sel):
            continue
        c = counts[sel]
        owner = np.repeat(sel, c)
        local = np.arange(c.sum()) - np.repeat(np.cumsum(c) - c, c)
        dyz = dims[owner, 1] * dims[owner, 2]
        dz = dims[owner, 2]
        ijk = lo[owner] + np.stack([local // dyz, (local % dyz) // dz, local % dz], axis=1)
        ap = ijk - a[owner]
        near_plane = np.abs(np.einsum("ij,ij->i", ap, normal[owner])) <= r
        owner, ijk, ap = owner[near_plane], ijk[near_plane], ap[near_plane]
        d = _distances_to_triangles(ap, ab[owner], ac[owner], ab_ab[owner], ab_ac[owner], ac_ac[owner])
        keep = d <= r
        index_parts.append((ijk[keep, 0] * ny + ijk[keep, 1]) * nz + ijk[keep, 2])
        dist_parts.append(d[keep] * h)
    if not index_parts:
        return np.zeros(0, np.int64), np.zeros(0)
    index, dist = np.concatenate(index_parts), np.concatenate(dist_parts)
    order = np.argsort(index, kind="stable")
    index, dist = index[order], dist[order]
    starts = np.nonzero(np.concatenate([[True], index[1:] != index[:-1]]))[0]
    return index[starts], np.minimum.reduceat(dist, starts)


# ----------------------------------------------------------------------------------------------
# Signed distance grid


@dataclasses.dataclass(frozen=True)
class SignedDistanceGrid:
    """Signed distance (m, negative inside) sampled at origin + voxel_size * (i, j, k).

    values[i, j, k] is the distance at x = origin[0] + i h, y = origin[1] + j h, z = origin[2] + k h.
    Within `band` of the surface the values are exact distances to the mesh (float32); farther out
    they come from a Euclidean distance transform of the voxelized solid (error below one voxel,
    never smaller in magnitude than band). Signs are exact everywhere (ray-parity voxelization).
    """

    origin: np.ndarray  # (3,) m, position of values[0, 0, 0]
    voxel_size: float  # m
    values: np.ndarray  # (nx, ny, nz) float32
    band: float  # m, half-width of the exact band

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.values.shape

    def points(self) -> np.ndarray:
        """Positions (nx, ny, nz, 3) of all samples."""
        axes = [self.origin[d] + self.voxel_size * np.arange(self.values.shape[d]) for d in range(3)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def sample(self, points: np.ndarray) -> np.ndarray:
        """Trilinear interpolation at points (N, 3); points outside the grid are clamped to it."""
        coords = (np.atleast_2d(points) - self.origin) / self.voxel_size
        return ndimage.map_coordinates(self.values, coords.T, order=1, mode="nearest")


def _voxelize(tri: np.ndarray, origin: np.ndarray, h: float, shape: tuple[int, int, int]) -> np.ndarray:
    """Inside mask of a closed mesh at the grid points, by counting signed ray crossings along +x."""
    nx, ny, nz = shape
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    normal_x = (b[:, 1] - a[:, 1]) * (c[:, 2] - a[:, 2]) - (b[:, 2] - a[:, 2]) * (c[:, 1] - a[:, 1])
    keep = normal_x != 0.0
    tri, normal_x = tri[keep], normal_x[keep]
    yz = (tri[:, :, 1:] - origin[1:]) / h  # grid units
    lo = np.ceil(yz.min(axis=1)).astype(np.int64)
    hi = np.floor(yz.max(axis=1)).astype(np.int64)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [ny - 1, nz - 1])
    count_y = np.maximum(hi[:, 0] - lo[:, 0] + 1, 0)
    count_z = np.maximum(hi[:, 1] - lo[:, 1] + 1, 0)
    counts = count_y * count_z
    owner = np.repeat(np.arange(len(tri)), counts)
    local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    jy = lo[owner, 0] + local // count_z[owner]
    kz = lo[owner, 1] + local % count_z[owner]
    # Barycentric coordinates of the column (jy, kz) in the triangle's yz projection, with a
    # half-open edge rule so a column through a shared edge is counted exactly once.
    p = np.stack([jy, kz], 1).astype(np.float64)
    v0, v1, v2 = yz[owner, 0], yz[owner, 1], yz[owner, 2]

    def edge(u, w, q):
        return (w[:, 0] - u[:, 0]) * (q[:, 1] - u[:, 1]) - (w[:, 1] - u[:, 1]) * (q[:, 0] - u[:, 0])

    def top_left(u, w, sign):
        d = (w - u) * sign[:, None]
        return (d[:, 1] > 0) | ((d[:, 1] == 0) & (d[:, 0] < 0))

    area = edge(v0, v1, v2)
    sign = np.sign(area)
    e0, e1, e2 = edge(v1, v2, p) * sign, edge(v2, v0, p) * sign, edge(v0, v1, p) * sign
    inside = ((e0 > 0) | ((e0 == 0) & top_left(v1, v2, sign))) \
        & ((e1 > 0) | ((e1 == 0) & top_left(v2, v0, sign))) \
        & ((e2 > 0) | ((e2 == 0) & top_left(v0, v1, sign)))
    owner, jy, kz, p = owner[inside], jy[inside], kz[inside], p[inside]
    e0, e1, e2, area = e0[inside], e1[inside], e2[inside], np.abs(area[inside])
    x_hit = (e0 * tri[owner, 0, 0] + e1 * tri[owner, 1, 0] + e2 * tri[owner, 2, 0]) / area
    # Ray along +x enters the solid where the outward normal has normal_x < 0.
    step = np.where(normal_x[owner] < 0, 1, -1)
    first_inside_index = np.ceil((x_hit - origin[0]) / h).astype(np.int64)
    crossings = np.zeros((ny, nz, nx + 1), dtype=np.int32)
    np.add.at(crossings, (jy, kz, np.clip(first_inside_index, 0, nx)), step)
    winding = np.cumsum(crossings[:, :, :nx], axis=2)
    return np.transpose(winding > 0, (2, 0, 1))


def compute_sdf_grid(vertices: np.ndarray, faces: np.ndarray, voxel_size: float,
                     padding: float | None = None, band_voxels: float = 2.0) -> SignedDistanceGrid:
    """Signed distance grid over the mesh's bounding box plus padding (default 3 voxels)."""
    h = float(voxel_size)
    if not h > 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    pad = 3.0 * h if padding is None else float(padding)
    lo = vertices.min(axis=0) - pad
    hi = vertices.max(axis=0) + pad
    shape = tuple(int(np.ceil((hi[d] - lo[d]) / h)) + 1 for d in range(3))
    # A sub-voxel shift keeps grid points off the mesh's (often axis-aligned) vertices and edges.
    origin = lo - 0.5 * h + h * np.array([0.1234567, 0.2345678, 0.3456789])
    tri = vertices[faces]
    inside = _voxelize(tri, origin, h, shape)
    # Approximate distance everywhere from the voxelization (error below one voxel) ...
    outside_dist = ndimage.distance_transform_edt(~inside) * h
    inside_dist = ndimage.distance_transform_edt(inside) * h
    approx = np.where(inside, -(inside_dist - 0.5 * h), outside_dist - 0.5 * h)
    # ... exact within the band, where the particle contact is resolved.
    band = band_voxels * h
    values = (np.sign(approx) * np.maximum(np.abs(approx), band)).astype(np.float32)
    flat, exact = band_distances(tri, origin, h, shape, band)
    within = np.unravel_index(flat, shape)
    values[within] = np.where(inside[within], -exact, exact)
    return SignedDistanceGrid(origin=origin, voxel_size=h, values=values, band=band)
