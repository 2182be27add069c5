"""The procedural ``shapes`` set: thousands of distinct, hand-sized, watertight objects.

Three families, each object drawn from its own generator
``np.random.default_rng(SeedSequence([seed, SHAPES_STREAM, index]))``, so object ``index`` is the
same mesh whatever the set's count (``shapes?n=100`` is the first 100 objects of ``shapes``):

* ``superquadric``: a superellipsoid with random semi-axes; one exponent in 0.1-0.4 (flat or
  straight sides), the other in 0.1-1.2 (a box at 0.1, round at 1, pinched above);
* ``union``: 2-4 convex primitives (box, cylinder, sometimes an ellipsoid; the first may be a
  superellipsoid) with random sizes, axes vertical or horizontal, half of them turned parallel
  to the first, each holding the object's origin, joined;
* ``hull``: the convex hull of 3-8 random point pairs ``p, -p`` near an ellipsoid, or (half of
  them) of such a polygon extruded along z: centrally symmetric, so the faces come in parallel
  pairs (qhull, deterministic).

Doubly curved surfaces offer the mesh ground truth almost no antipodal grasp (an ellipsoid: none
of 7900 candidates, a lying cylinder: 5400 of 7000), so every family keeps flat or straight sides.

Meshes: every superquadric and union is *star-shaped* about its origin (a convex set holding the
origin is, and so is a union of such sets), so its surface is a radial function ``r(d)`` over
directions: the maximum of its primitives' ray exits. The mesh is the level-4 icosphere (2562
vertices) with each unit vertex ``d`` moved to ``r(d) d``: watertight with a consistent winding
by construction (the map keeps every triangle's orientation about the origin). The ray exits
need only ``+ - * / sqrt`` (exact in IEEE arithmetic, whatever SIMD kernel runs), the turns take
their sines from :mod:`vpenv.numerics`, products go through :func:`vpenv.numerics.matmul` and the
superellipsoid's powers through the C library's ``pow``: the same vertices, bit for bit, on every
CPU.

Collision pieces are convex and known exactly: the mesh's hull (superquadric, hull) or one hull
per primitive of a union, so no object needs a convex decomposition.

Size (the hand's 0.085 m aperture): each object is stretched along y and z (factors 0.7-1.6
and 0.7-2.8), then scaled uniformly so that its middle extent along the object axes is drawn in
0.035-0.08 m, shrunk if its largest extent would pass 0.20 m. So the two smaller axis-aligned
widths fit the hand, and on whichever side it rests a horizontal width does (the ``boxes`` only
promise their thin side, which is vertical when a box lies flat).

Split: by a hash of the object's generator seed, not by its position: object ``index`` is a test
object when the first word of ``SeedSequence([seed, SHAPES_STREAM, index]).generate_state(2)`` is
divisible by 5 (about 20 %), the second word picks its family. Train and test are disjoint, and
an object keeps its split for any count.

Meshes are built on first use (a few ms each, :class:`ShapeModel`): listing 2000 shapes builds none.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh
from numpy.typing import NDArray

from vpenv import numerics
from vpenv.objects.model import ObjectModel

#: Objects in ``shapes`` unless ``shapes?n=N`` says otherwise.
DEFAULT_SHAPES = 2000
#: The stream word of the shapes' generators (boxes use 1, cylinders 2).
SHAPES_STREAM = 3
#: The families, in the order the hash's second word picks them.
FAMILIES: tuple[str, ...] = ("superquadric", "union", "hull")
#: ``hash % TEST_MODULUS == 0`` is a test object.
TEST_MODULUS = 5
#: What the middle object-frame extent is scaled to (m), drawn uniformly: two of the three widths
#: fit the hand's 0.085 m aperture, so an object resting on any side has a graspable width.
MIDDLE_SIDE = (0.035, 0.08)
#: Largest object-frame extent (m) after scaling.
MAX_EXTENT = 0.20
#: Icosphere subdivisions of the radial meshes (4: 2562 vertices, 5120 faces).
SUBDIVISIONS = 4
#: Vertices of the level-3 icosphere (the first ones of every finer level): the stable-pose hull.
POSE_VERTICES = 10 * 4**3 + 2
#: Stretch factors along the object's y and z axes before sizing (elongated shapes: bottles, bars).
STRETCH_Y = (0.7, 1.6)
STRETCH_Z = (0.7, 2.8)
#: Range of a superellipsoid's exponents: one of the two is "flat" (box-like or straight sides),
#: the other anything convex. The mesh ground truth finds almost no antipodal grasp on doubly
#: curved surfaces (an ellipsoid: none of 7900 candidates), so each object keeps flat or straight sides.
FLAT_EXPONENT = (0.1, 0.4)
EXPONENTS = (0.1, 1.2)
#: Kinds of a union's further primitives and their weights (ellipsoids are bumps: rarely graspable).
UNION_KINDS = ("box", "cylinder", "ellipsoid")
UNION_WEIGHTS = (0.45, 0.45, 0.10)

_POW = np.frompyfunc(math.pow, 2, 1)  # the C library's pow (numpy's float64 power is per-CPU SIMD code)


def _pow(x: NDArray[np.float64], p: float) -> NDArray[np.float64]:
    """``x ** p`` for ``x >= 0`` element by element with the C library's ``pow`` (same on every CPU)."""
    # numpy's stubs type a ufunc's result as a scalar or an array; an array in gives an array
    return _POW(np.asarray(x, dtype=np.float64), float(p)).astype(np.float64)  # type: ignore[union-attr]


def shape_seed(seed: int, index: int) -> np.random.SeedSequence:
    """The seed sequence of object ``index`` of ``shapes`` generated with ``seed``."""
    if index < 0:
        raise ValueError(f"shape index must be >= 0, got {index}")
    return np.random.SeedSequence([int(seed), SHAPES_STREAM, int(index)])


def shape_split_and_family(seed: int, index: int) -> tuple[str, str]:
    """``(split, family)`` of object ``index`` from its seed's hash (module docstring)."""
    words = shape_seed(seed, index).generate_state(2)
    split = "test" if int(words[0]) % TEST_MODULUS == 0 else "train"
    return split, FAMILIES[int(words[1]) % len(FAMILIES)]


# ------------------------------------------------------------------------------ geometry
def unit_icosphere(subdivisions: int = SUBDIVISIONS) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Unit vertices and faces of an icosphere, normalised with :func:`vpenv.numerics.norm` after
    every subdivision (trimesh's own icosphere normalises with a BLAS product)."""
    ico = trimesh.creation.icosahedron()
    vertices, faces = np.asarray(ico.vertices, dtype=np.float64), np.asarray(ico.faces, dtype=np.int64)
    vertices = vertices / numerics.norm(vertices)[:, None]
    for _ in range(int(subdivisions)):
        vertices, faces = trimesh.remesh.subdivide(vertices, faces)
        vertices = vertices / numerics.norm(vertices)[:, None]
    return vertices, np.asarray(faces, dtype=np.int64)


def _rotation(yaw: float, tilt: float) -> NDArray[np.float64]:
    """``Rz(yaw) @ Rx(tilt)`` (columns: the primitive's axes in the object frame)."""
    cy, sy = float(numerics.cos(yaw)), float(numerics.sin(yaw))
    ct, st = float(numerics.cos(tilt)), float(numerics.sin(tilt))
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, ct, -st], [0.0, st, ct]])
    return numerics.matmul(rz, rx)


def _dot3(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def _slab_exit(origin: NDArray[np.float64], d: NDArray[np.float64], half: NDArray[np.float64]) -> NDArray[np.float64]:
    """Exit distance of rays ``origin + t d`` (origin inside) from the box ``|x_i| <= half_i``
    over the axes given by ``half`` (``inf`` for an unbounded axis)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(d > 0, half, -half)
        t = np.where(d != 0, (bound - origin) / d, np.inf)
    return np.where(np.isfinite(half), t, np.inf).min(axis=-1)


def _ellipsoid_exit(
    origin: NDArray[np.float64], d: NDArray[np.float64], axes: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Exit distance from the ellipsoid ``sum((x / axes)^2) <= 1`` (origin inside)."""
    q, v = origin / axes, d / axes
    a = _dot3(v, v)
    b = 2.0 * _dot3(np.broadcast_to(q, v.shape), v)
    c = _dot3(q, q) - 1.0
    return (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)


def _cylinder_exit(origin: NDArray[np.float64], d: NDArray[np.float64], radius: float, half_height: float):
    """Exit distance from the cylinder ``x^2 + y^2 <= radius^2, |z| <= half_height`` (origin inside)."""
    qx, qy = origin[0] / radius, origin[1] / radius
    vx, vy = d[:, 0] / radius, d[:, 1] / radius
    a = vx * vx + vy * vy
    b = 2.0 * (qx * vx + qy * vy)
    c = qx * qx + qy * qy - 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        side = np.where(a > 0, (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * np.where(a > 0, a, 1.0)), np.inf)
    top = _slab_exit(origin[None, 2:3], d[:, 2:3], np.array([half_height]))
    return np.minimum(side, top)


def _superellipsoid_radius(d: NDArray[np.float64], axes: NDArray[np.float64], e1: float, e2: float):
    """Radial function of the superellipsoid centred at the origin along unit rows ``d`` (its frame):
    ``F(d) ** (-e1 / 2)`` with ``F = (|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1)``."""
    x, y, z = (np.abs(d[:, i]) / axes[i] for i in range(3))
    horizontal = _pow(_pow(x, 2.0 / e2) + _pow(y, 2.0 / e2), e2 / e1)
    return _pow(horizontal + _pow(z, 2.0 / e1), -e1 / 2.0)


class _Primitive:
    """A convex primitive holding the object's origin: kind, sizes, turn and centre (object frame)."""

    def __init__(self, kind: str, size: NDArray[np.float64], rotation, centre, exponents=(1.0, 1.0)) -> None:
        self.kind, self.size, self.rotation = kind, np.asarray(size, dtype=np.float64), rotation
        self.centre, self.exponents = np.asarray(centre, dtype=np.float64), exponents

    def local_exit(self, origin: NDArray[np.float64], d: NDArray[np.float64]) -> NDArray[np.float64]:
        """Exit distance of rays from ``origin`` (primitive frame) along unit rows ``d``."""
        if self.kind == "box":
            return _slab_exit(origin, d, self.size)
        if self.kind == "ellipsoid":
            return _ellipsoid_exit(origin, d, self.size)
        if self.kind == "cylinder":
            return _cylinder_exit(origin, d, float(self.size[0]), float(self.size[2]))
        if self.kind == "superquadric":
            if np.any(origin != 0.0):
                raise ValueError("a superellipsoid primitive must be centred at the object's origin")
            return _superellipsoid_radius(d, self.size, *self.exponents)
        raise ValueError(f"unknown primitive {self.kind!r}")

    def exit(self, directions: NDArray[np.float64]) -> NDArray[np.float64]:
        """Distance from the object's origin to this primitive's surface along unit rows (object frame)."""
        local_dirs = numerics.matmul(directions, self.rotation)  # R^T d, row by row
        origin = numerics.matmul(-self.centre[None], self.rotation)[0]
        return self.local_exit(origin, local_dirs)


def _draw_exponents(rng: np.random.Generator) -> tuple[float, float]:
    """Superellipsoid exponents ``(e1, e2)``: one in :data:`FLAT_EXPONENT` (flat or straight sides),
    the other in :data:`EXPONENTS`, which one drawn at random."""
    flat, other = float(rng.uniform(*FLAT_EXPONENT)), float(rng.uniform(*EXPONENTS))
    return (flat, other) if rng.random() < 0.5 else (other, flat)


def _draw_primitive(rng: np.random.Generator, kind: str, at_origin: bool, base_yaw: float = 0.0) -> _Primitive:
    """A primitive of ``kind`` (relative units) holding the origin, centred there when ``at_origin``.

    Its axis is vertical or horizontal; half the time its yaw is ``base_yaw`` or a quarter turn
    from it (faces parallel to the first primitive's, as on most made objects), else random."""
    exponents = (1.0, 1.0)
    if kind == "superquadric":
        size, exponents = rng.uniform(0.5, 1.0, 3), _draw_exponents(rng)
    elif kind == "cylinder":
        radius, half_height = rng.uniform(0.25, 0.6), rng.uniform(0.3, 1.0)
        size = np.array([radius, radius, half_height])
    else:
        size = rng.uniform(0.2, 0.8, 3)
    yaw = float(rng.uniform(-math.pi, math.pi))
    if rng.random() < 0.5:
        yaw = base_yaw + float(rng.choice([0.0, math.pi / 2]))
    tilt = float(rng.choice([0.0, math.pi / 2]))
    rotation = _rotation(yaw, tilt)
    primitive = _Primitive(kind, size, rotation, np.zeros(3), exponents)
    if not at_origin:
        # the origin sits at a fraction of the way to the surface along a random local direction
        u = rng.normal(size=3)
        u = u / numerics.norm(u)
        depth = rng.uniform(0.2, 0.75) * float(primitive.local_exit(np.zeros(3), u[None])[0])
        primitive.centre = -numerics.matvec(rotation, depth * u)
    return primitive


def outward_hull(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh``'s convex hull (qhull) with every face turned to face away from the hull's centroid.

    qhull's triangulation of nearly coplanar points (a superellipsoid's almost flat top) can leave
    a sliver facing inwards; trimesh's stable-pose search then never finds the centre of mass
    inside the hull and loops for ever. The orientation test sums in index order.
    """
    hull = trimesh.convex.convex_hull(np.asarray(mesh.vertices, dtype=np.float64))
    faces = np.array(hull.faces, dtype=np.int64)
    corners = np.asarray(hull.vertices, dtype=np.float64)[faces]
    inner = corners.reshape(-1, 3).mean(axis=0)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    offset = corners.mean(axis=1) - inner
    facing_in = normal[:, 0] * offset[:, 0] + normal[:, 1] * offset[:, 1] + normal[:, 2] * offset[:, 2] < 0
    faces[facing_in] = faces[facing_in][:, ::-1]
    return trimesh.Trimesh(vertices=hull.vertices, faces=faces, process=False)


class ShapeMesh(trimesh.Trimesh):
    """A shape's mesh: a trimesh whose ``convex_hull`` is :func:`outward_hull` (stable poses,
    collision pieces and the convexity test all read it)."""

    @property
    def convex_hull(self) -> trimesh.Trimesh:
        return outward_hull(self)


def _radial_mesh(radius: NDArray[np.float64], directions, faces) -> trimesh.Trimesh:
    return trimesh.Trimesh(vertices=directions * radius[:, None], faces=faces, process=False)


def _hull(points: NDArray[np.float64]) -> trimesh.Trimesh:
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _draw_family(
    rng: np.random.Generator, family: str, directions, faces
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh], dict]:
    """Mesh, convex collision pieces and parameters of one object in relative units."""
    if family == "superquadric":
        primitive = _draw_primitive(rng, "superquadric", at_origin=True)
        primitive.rotation = np.eye(3)
        mesh = _radial_mesh(primitive.exit(directions), directions, faces)
        params = {"axes": primitive.size.tolist(), "exponents": list(primitive.exponents)}
        return mesh, [mesh.convex_hull], params
    if family == "union":
        count = int(rng.integers(2, 5))
        first = str(rng.choice(["superquadric", "box", "cylinder"]))
        kinds = [first] + [str(k) for k in rng.choice(UNION_KINDS, size=count - 1, p=UNION_WEIGHTS)]
        base_yaw = float(rng.uniform(-math.pi, math.pi))
        primitives = [_draw_primitive(rng, kind, i == 0, base_yaw) for i, kind in enumerate(kinds)]
        exits = np.stack([p.exit(directions) for p in primitives])
        mesh = _radial_mesh(exits.max(axis=0), directions, faces)
        parts = [_hull(directions * e[:, None]) for e in exits]
        return mesh, parts, {"primitives": kinds}
    if family == "hull":
        count = int(rng.integers(3, 9))
        prism = bool(rng.random() < 0.5)
        u = rng.normal(size=(count, 3))
        if prism:
            u[:, 2] = 0.0
        u = u / numerics.norm(u)[:, None]
        axes = np.array([1.0, rng.uniform(0.4, 1.0), rng.uniform(0.4, 1.5)])
        points = u * rng.uniform(0.6, 1.0, (count, 1)) * axes
        points = np.concatenate([points, -points])  # centrally symmetric: faces in parallel pairs
        if prism:  # the polygon extruded along z
            half = rng.uniform(0.3, 1.0)
            points = np.concatenate([points + [0.0, 0.0, half], points - [0.0, 0.0, half]])
        mesh = _hull(points)
        return mesh, [mesh], {"point_pairs": count, "prism": prism}
    raise ValueError(f"unknown shape family {family!r}; expected one of {FAMILIES}")


def make_shape(
    seed: int, index: int, subdivisions: int = SUBDIVISIONS
) -> tuple[trimesh.Trimesh, list[trimesh.Trimesh], dict]:
    """Object ``index`` of ``shapes`` with ``seed``: ``(mesh, convex collision pieces, params)``,
    in metres, sized for the hand (module docstring). The same bits on every CPU."""
    _, family = shape_split_and_family(seed, index)
    rng = np.random.default_rng(shape_seed(seed, index))
    directions, faces = unit_icosphere(subdivisions)
    mesh, parts, params = _draw_family(rng, family, directions, faces)
    # a stretch along y and z (a linear map keeps convex pieces convex and the mesh star-shaped),
    # then one scale that sets the thin side and caps the largest extent
    stretch = np.array([1.0, rng.uniform(*STRETCH_Y), rng.uniform(*STRETCH_Z)])
    vertices = mesh.vertices * stretch
    extents = np.sort(vertices.max(axis=0) - vertices.min(axis=0))
    middle = rng.uniform(*MIDDLE_SIDE)
    scale = min(middle / float(extents[1]), MAX_EXTENT / float(extents[2]))
    mesh = ShapeMesh(vertices=vertices * scale, faces=mesh.faces, process=False)
    parts = [trimesh.Trimesh(vertices=p.vertices * stretch * scale, faces=p.faces, process=False) for p in parts]
    params = {
        "family": family,
        "seed": int(seed),
        "index": int(index),
        "stretch": stretch.tolist(),
        "scale": scale,
        **params,
    }
    return mesh, parts, params


class ShapeModel(ObjectModel):
    """One object of ``shapes``; its mesh and collision pieces are made on first use."""

    def __init__(self, seed: int, index: int, split: str, family: str) -> None:
        super().__init__(
            name=f"shape_{index:04d}",
            category="other",
            split=split,
            source=f"shapes(seed={seed})",
            loader=self._make,
            params={"family": family, "seed": int(seed), "index": int(index)},
        )

    def _make(self) -> trimesh.Trimesh:
        mesh, parts, params = make_shape(self.params["seed"], self.params["index"])
        self._parts = parts
        self.params.update(params)
        return mesh

    def pose_mesh(self) -> trimesh.Trimesh:
        """The hull of the level-3 icosphere's share of the vertices (the first 642; all of a
        ``hull``'s): the resting orientations of the same surface from a quarter of the hull faces
        (trimesh's stable-pose search takes seconds on 5000). The scene still sets the full
        mesh's lowest point on the table."""
        vertices = np.asarray(self.mesh.vertices, dtype=np.float64)
        if self.params["family"] != "hull":
            vertices = vertices[:POSE_VERTICES]
        hull = outward_hull(trimesh.Trimesh(vertices=vertices, faces=np.zeros((0, 3), dtype=np.int64), process=False))
        return ShapeMesh(vertices=hull.vertices, faces=hull.faces, process=False)

    def collision_parts(self) -> list[trimesh.Trimesh]:
        """The exact convex pieces (module docstring); no decomposition is ever run."""
        if self._parts is None:
            self.mesh  # noqa: B018 - making the mesh sets the pieces
        assert self._parts is not None
        return self._parts


def make_shapes(count: int = DEFAULT_SHAPES, seed: int = 0, family: str | None = None) -> list[ShapeModel]:
    """The first ``count`` objects of ``shapes`` (meshes not yet made); only ``family`` when given.

    Raises:
        ValueError: for a non-positive ``count`` or an unknown ``family``.
    """
    if count <= 0:
        raise ValueError(f"count must be positive, got {count}")
    if family is not None and family not in FAMILIES:
        raise ValueError(f"unknown shape family {family!r}; expected one of {FAMILIES}")
    models = []
    for index in range(int(count)):
        split, kind = shape_split_and_family(seed, index)
        if family is None or kind == family:
            models.append(ShapeModel(seed, index, split, kind))
    return models
