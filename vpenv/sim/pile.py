"""Clutter piles on the table: a round's N objects, drawn from a pool of M, poured and settled.

**The pool** (:func:`pile_pool`): by default M = 25 objects, a fixed mix of 10 procedural boxes,
10 procedural cylinders (the first ten of each set's split) and 5 pybullet_data meshes
(:data:`DEFAULT_POOL_MESHES`: duck, mug and three ``random_urdfs`` blobs). Any object-set spec
(``boxes``, ``dir:PATH``, several joined by commas, ...) can be the pool instead: a set larger
than M gives M of its objects drawn with the pool seed, a smaller one is used whole.

**A round** (:meth:`Pile.pour`, everything drawn from ``numpy.random.default_rng(seed)``): N of the
pool's M objects (default 10) are drawn without replacement, then

* ``layout="pile"``: the objects are released one every ``release_interval`` (0.1 s), each with a
  uniformly random orientation at a random point of the pour square (``drop_half_size`` around
  ``centre``), its lowest point ``drop_height`` above whatever lies under it at that moment
  (bounding boxes, also of objects still falling); after the last release everything is
  simulated until it rests (:meth:`Scene.settle`). Damping (0.3 / 1.0 1/s) and rolling friction
  stand in for the rolling resistance that convex-hull cylinders lack (:class:`ContactParams`,
  the one definition of how an object touches the table and the others: the grasp trials of
  :class:`~vpenv.robot.GraspExecutor` use the same);
* ``layout="packed"`` (the VGN/GIGA "packed" scenes): each stands upright (its stable pose that
  keeps the model's z axis most vertical), at a random yaw and position in the ``packed_half_size``
  square, rejected when it comes within ``packed_gap`` of an object already standing (up to
  ``packed_tries`` positions; an object that finds no room is left out); then they settle.

An object whose centre of mass ends outside the workspace square (``workspace_half_size`` around
``centre``) or off the table is dropped again (a new pour pose, at most ``redrops`` times), then
left out; :class:`PileRound` records which objects were re-dropped and which were left out.

The physics runs in the pile's own PyBullet world (a :class:`Scene` with the same table), reset
to a new world's state (:meth:`Scene.reset_simulation`: no contact cache, solver or broadphase
state survives) before every pour and every re-settling, so a pile depends on its seed and
settings only, not on what the target scene held before nor on earlier rounds (a test pours after
other rounds and in another process); the settled objects are then placed in the target scene as
static bodies, like every other object there. A reset keeps no memory: its bodies have no visual
shapes, and the scene hands PyBullet (which keeps every vertex list and file name it is given) the
same vertex list and OBJ file of a model after every reset (:meth:`Scene.reset_simulation`).
:meth:`Pile.close` (or leaving ``with Pile(...)``) closes the world.

After a successful grasp :meth:`Pile.remove` takes the lifted object away and lets the rest of
the pile settle again (objects that leant on it may slide).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np
from numpy.typing import NDArray

from vpenv import numerics
from vpenv.geometry import make_pose
from vpenv.objects.model import ObjectModel
from vpenv.objects.sets import load_object_set
from vpenv.sim.dynamics import SettleResult
from vpenv.sim.physics_constants import OBJECT_DENSITY, SPINNING_FRICTION, TABLE_FRICTION, TIME_STEP
from vpenv.sim.scene import PlacedObject, Scene, resting_pose

FloatArray = NDArray[np.float64]

LAYOUTS = ("pile", "packed")
#: The pybullet_data meshes of the default pool (all in the set's train split).
DEFAULT_POOL_MESHES = ("duck", "mug", "random_001", "random_003", "random_014")
#: Boxes and cylinders in the default pool (each).
DEFAULT_POOL_SOLIDS = 10


def pile_pool(spec: str | None = None, size: int = 25, split: str | None = "train", seed: int = 0) -> list[ObjectModel]:
    """The M objects a round draws from (see the module docstring).

    Args:
        spec: an object-set spec, or ``None`` for the default mix (10 boxes, 10 cylinders,
            :data:`DEFAULT_POOL_MESHES`; then ``size`` must be 25 or less: the mix's first ``size``).
        size: M.
        split: the objects' split (``"train"``, ``"test"``, ``"all"``/``None``).
        seed: seed of the procedural sets and of the draw from a larger set.

    Raises:
        ValueError: a set that cannot be loaded (the loader's reason), or that has no objects.
    """
    if isinstance(size, bool) or int(size) != size or size < 1:
        raise ValueError(f"pool size must be a positive integer, got {size!r}")
    size = int(size)
    if spec is None:
        models = _default_mix(split, seed)
    else:
        try:
            models = load_object_set(spec, split=split, seed=seed)
        except (ValueError, OSError) as exc:
            raise ValueError(f"cannot load the pile's object set {spec!r}: {exc}") from exc
        if len(models) > size:
            keep = np.sort(np.random.default_rng([seed, size]).choice(len(models), size, replace=False))
            models = [models[i] for i in keep]
    if not models:
        raise ValueError(f"the pile's object set {spec or 'default'!r} has no {split or 'all'} objects")
    return models[:size]


#: pybullet_data meshes of :func:`fitting_pool` (the random_urdfs whose middle extent is under 0.07 m).
FITTING_POOL_MESHES = ("random_009", "random_014", "random_023", "random_033", "random_074")


def middle_extent(model: ObjectModel) -> float:
    """The middle of the mesh's three bounding-box extents (m): the width a parallel gripper must
    span to grasp the object across it from above when it lies on its largest face."""
    return float(np.sort(np.asarray(model.mesh.extents, dtype=np.float64))[1])


def fitting_pool(width: float, size: int = 25, seed: int = 1) -> list[ObjectModel]:
    """A pool of objects a gripper opening to ``width`` can grasp however they land: the first
    10 procedural boxes and the first 10 cylinders of the generator ``seed`` (all splits; seed 1
    by default, so none is an object the shipped classifier was trained on) whose
    :func:`middle_extent` is at most ``width``, then :data:`FITTING_POOL_MESHES` that pass the same
    test; the first ``size`` of these.

    Raises:
        ValueError: fewer than ``size`` objects pass.
    """
    if not (np.isfinite(width) and width > 0):
        raise ValueError(f"width must be a positive distance (m), got {width!r}")
    chosen: list[ObjectModel] = []
    for spec in ("boxes", "cylinders"):
        fits = [m for m in load_object_set(spec, split="all", seed=seed) if middle_extent(m) <= width]
        chosen += fits[:DEFAULT_POOL_SOLIDS]
    meshes = {m.name: m for m in load_object_set("pybullet", split="all") if m.name in FITTING_POOL_MESHES}
    chosen += [meshes[n] for n in FITTING_POOL_MESHES if n in meshes and middle_extent(meshes[n]) <= width]
    if len(chosen) < size:
        raise ValueError(f"only {len(chosen)} objects of the fitting pool are at most {width} m wide; need {size}")
    return chosen[:size]


def _default_mix(split: str | None, seed: int) -> list[ObjectModel]:
    boxes = load_object_set("boxes", split=split, seed=seed)[:DEFAULT_POOL_SOLIDS]
    cylinders = load_object_set("cylinders", split=split, seed=seed)[:DEFAULT_POOL_SOLIDS]
    meshes = {m.name: m for m in load_object_set("pybullet", split="all")}
    missing = [name for name in DEFAULT_POOL_MESHES if name not in meshes]
    if missing:
        raise ValueError(f"pybullet_data lacks the default pool's meshes {missing}")
    return boxes + cylinders + [meshes[name] for name in DEFAULT_POOL_MESHES]


@dataclass(frozen=True)
class ContactParams:
    """How a pile object touches the table and the other objects, in every physics world that
    moves the pile's objects: pouring and re-settling (:class:`Pile`) and the grasp trials
    (:class:`~vpenv.robot.GraspExecutor`). SI units; frictions are PyBullet's coefficients (it
    multiplies the two bodies' at a contact), damping in 1/s.

    Attributes:
        density: kg/m^3 (mass = mesh volume x density, the mesh's inertia).
        friction: the object's lateral friction (object on object: its square).
        table_friction: the table's lateral friction.
        spinning_friction, rolling_friction: the object's torsional and rolling friction
            (rolling friction and damping stand in for the rolling resistance a convex-hull
            cylinder lacks: without them cylinders roll off the table).
        linear_damping, angular_damping: velocity damping of the object.
    """

    density: float = OBJECT_DENSITY
    friction: float = 0.9
    table_friction: float = TABLE_FRICTION
    spinning_friction: float = SPINNING_FRICTION
    rolling_friction: float = 0.002
    linear_damping: float = 0.3
    angular_damping: float = 1.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            least_ok = value > 0 if name in ("density", "friction", "table_friction") else value >= 0
            if isinstance(value, bool) or not (np.isfinite(value) and least_ok):
                raise ValueError(f"ContactParams.{name} must be finite and positive, got {value!r}")

    def add(self, world: Scene, model: ObjectModel, pose: FloatArray) -> PlacedObject:
        """``model`` at ``pose`` in ``world`` as a dynamic body with these contacts (no visual
        shape: a physics world's body is never rendered)."""
        return world.add_object_dynamic(
            model,
            pose,
            self.density,
            self.friction,
            self.spinning_friction,
            self.rolling_friction,
            self.linear_damping,
            self.angular_damping,
            visual=False,
        )

    def reset_world(self, world: Scene) -> None:
        """Reset ``world`` to a new world's state (:meth:`Scene.reset_simulation`) and give its
        table :attr:`table_friction`."""
        world.reset_simulation()
        if world.table_id is not None:
            world.client.changeDynamics(world.table_id, -1, lateralFriction=self.table_friction)


@dataclass(frozen=True)
class PileParams:
    """Pile settings (SI units; module docstring); ``contact``: :class:`ContactParams`."""

    num_objects: int = 10
    layout: str = "pile"
    centre: tuple[float, float] = (0.0, 0.0)
    drop_half_size: float = 0.1
    packed_half_size: float = 0.15
    workspace_half_size: float = 0.25
    drop_height: float = 0.02
    release_interval: float = 0.1
    drop_gap: float = 0.005
    contact: ContactParams = ContactParams()
    time_step: float = TIME_STEP
    max_settle_time: float = 3.0
    linear_tolerance: float = 0.005
    angular_tolerance: float = 0.05
    rest_time: float = 0.2
    redrops: int = 2
    packed_gap: float = 0.004
    packed_tries: int = 100

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", tuple(float(v) for v in self.centre))
        if not isinstance(self.contact, ContactParams):
            raise TypeError(f"PileParams.contact must be a ContactParams, got {type(self.contact).__name__}")
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {self.layout!r}")
        counts = {"num_objects": 1, "redrops": 0, "packed_tries": 1}
        for name, least in counts.items():
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < least:
                raise ValueError(f"PileParams.{name} must be an integer >= {least}, got {value!r}")
        for name, value in asdict(self).items():
            if name in counts or name in ("layout", "centre", "contact"):
                continue
            least_ok = value >= 0 if name in ("drop_height", "drop_gap") else value > 0
            if not (np.isfinite(value) and least_ok):
                raise ValueError(
                    f"PileParams.{name} must be finite and {'>= 0' if name.startswith('drop_') else '> 0'}, got {value}"
                )
        square = self.drop_half_size if self.layout == "pile" else self.packed_half_size
        if square > self.workspace_half_size:
            raise ValueError(f"the {self.layout} square must lie inside the workspace square")


@dataclass
class PileRound:
    """One round's pile.

    Attributes:
        seed, layout: what made it.
        drawn: names of the N objects drawn, in pour order.
        objects: the pile's objects in the target scene (static), in pour order; objects that
            were left out, grasped or lost are not in it.
        redropped: name -> how many times the object was dropped again (it left the workspace).
        removed: names of the objects left out of the pour (outside the workspace after
            ``redrops`` re-drops; for ``packed``, also no room to stand).
        grasped: names taken away by :meth:`Pile.remove`, in order.
        lost: names that left the workspace when the pile settled again after a removal.
        pour_time: simulated seconds of the pour (``layout="pile"``: the releases).
        settle_time: simulated seconds from the pour's end until everything rested.
        redrop_time: simulated seconds of the settling after re-drops.
        phases: settle phases of the pour (1 + one per batch of re-drops).
        at_rest: every object was at rest when the last phase ended.
        max_penetration: deepest contact between bodies when it ended (m).
        seconds: wall time of the pour.
    """

    seed: int
    layout: str
    drawn: tuple[str, ...]
    objects: list[PlacedObject]
    redropped: dict[str, int] = field(default_factory=dict)
    removed: list[str] = field(default_factory=list)
    grasped: list[str] = field(default_factory=list)
    lost: list[str] = field(default_factory=list)
    pour_time: float = 0.0
    settle_time: float = 0.0
    redrop_time: float = 0.0
    phases: int = 0
    at_rest: bool = True
    max_penetration: float = 0.0
    seconds: float = 0.0

    def poses(self) -> FloatArray:
        """``(n, 4, 4)`` poses of the pile's objects (pour order)."""
        return np.array([o.pose for o in self.objects]).reshape(-1, 4, 4)


def _random_rotation(rng: np.random.Generator) -> FloatArray:
    q = rng.normal(size=4)
    q /= numerics.norm(q)  # np.linalg.norm of a vector is a BLAS dot (last bits per CPU kernel)
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


class Pile:
    """Clutter rounds in ``scene`` (module docstring).

    Args:
        scene: the target scene (must have a table); the pile adds and removes only its own objects.
        pool: the M objects (:func:`pile_pool`), or an object-set spec for it; ``None``: the default mix.
        params: :class:`PileParams`.
        pool_size, split, object_seed: passed to :func:`pile_pool` when ``pool`` is a spec or ``None``.

    Raises:
        ValueError: a pile larger than the pool, a pool that cannot be loaded, a scene without table.
    """

    def __init__(
        self,
        scene: Scene,
        pool: list[ObjectModel] | str | None = None,
        params: PileParams | None = None,
        pool_size: int = 25,
        split: str | None = "train",
        object_seed: int = 0,
    ) -> None:
        if not isinstance(scene, Scene):
            raise TypeError(f"scene must be a Scene, got {type(scene).__name__}")
        if scene.table_id is None:
            raise ValueError("a pile needs a scene with a table")
        self.scene = scene
        self.params = PileParams() if params is None else params
        if pool is None or isinstance(pool, str):
            pool = pile_pool(pool, pool_size, split, object_seed)
        self.pool = list(pool)
        if not self.pool or not all(isinstance(m, ObjectModel) for m in self.pool):
            raise ValueError("the pile's pool must be a non-empty list of ObjectModels")
        if self.params.num_objects > len(self.pool):
            raise ValueError(
                f"a pile of {self.params.num_objects} objects needs at least that many in its object set, "
                f"which has {len(self.pool)}"
            )
        self.round: PileRound | None = None
        self._physics: Scene | None = None

    # -- queries -----------------------------------------------------------------------------
    @property
    def objects(self) -> tuple[PlacedObject, ...]:
        """The current round's objects still in the scene."""
        return () if self.round is None else tuple(self.round.objects)

    def _in_workspace(self, pose: FloatArray, model: ObjectModel) -> bool:
        p = self.params
        com = numerics.transform(model.center_mass, pose)
        inside = np.all(np.abs(com[:2] - np.asarray(p.centre)) <= p.workspace_half_size)
        return bool(inside and com[2] > 0.0)

    def new_world(self) -> Scene:
        """A new physics world like the pile's: the scene's table with the pile's table friction
        (the caller closes it)."""
        scene = Scene(table=True, table_size=self.scene.table_size, table_thickness=self.scene.table_thickness)
        scene.client.changeDynamics(scene.table_id, -1, lateralFriction=self.params.contact.table_friction)
        return scene

    def _world(self) -> Scene:
        """The pile's physics world, reset to a new world's state (module docstring)."""
        if self._physics is None or self._physics.is_closed:
            self._physics = self.new_world()
        else:
            self.params.contact.reset_world(self._physics)
        return self._physics

    def close(self) -> None:
        """Close the pile's physics world (the scene and its objects stay); safe to call twice."""
        if self._physics is not None:
            self._physics.close()
            self._physics = None

    def __enter__(self) -> Pile:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _region(self) -> tuple[FloatArray, FloatArray]:
        half = np.array([*self.scene.table_size, 0.0]) / 2.0
        return np.array([-half[0], -half[1], -0.05]) - 0.05, np.array([half[0], half[1], 10.0]) + 0.05

    def _add(self, world: Scene, model: ObjectModel, pose: FloatArray) -> PlacedObject:
        return self.params.contact.add(world, model, pose)

    def _settle(self, world: Scene) -> SettleResult:
        p = self.params
        return world.settle(
            p.max_settle_time, p.time_step, p.linear_tolerance, p.angular_tolerance, p.rest_time, self._region()
        )

    # -- pouring -----------------------------------------------------------------------------
    def _drop_pose(self, model: ObjectModel, rng: np.random.Generator, boxes: list) -> FloatArray:
        """A pour pose above the pour square whose world bounding box is clear of ``boxes``
        (``(lower (3,), upper (3,))`` each; the new one is appended)."""
        p = self.params
        rotation = _random_rotation(rng)
        xy = np.asarray(p.centre) + rng.uniform(-p.drop_half_size, p.drop_half_size, size=2)
        local = numerics.matmul(model.mesh.vertices - model.center_mass, rotation.T)  # about the centre of mass
        lo, hi = local.min(axis=0), local.max(axis=0)
        z = p.drop_height - lo[2]
        for other_lo, other_hi in boxes:
            apart = np.any(xy + lo[:2] > other_hi[:2] + p.drop_gap) or np.any(xy + hi[:2] < other_lo[:2] - p.drop_gap)
            if not apart:
                z = max(z, other_hi[2] + p.drop_gap - lo[2])
        com = np.array([*xy, z])
        boxes.append((com + lo, com + hi))
        return make_pose(rotation, com - numerics.matvec(rotation, model.center_mass))

    @staticmethod
    def _boxes(world: Scene) -> list:
        """World bounding boxes of the bodies in ``world`` where they are now (also in flight)."""
        return [tuple(np.asarray(b, dtype=np.float64) for b in world.client.getAABB(o.body_id)) for o in world.objects]

    def _pour_stream(self, world: Scene, models: list[ObjectModel], rng: np.random.Generator) -> float:
        """Release ``models`` one every ``release_interval`` s, each just above what lies under it
        at that moment; returns the simulated seconds (the objects are still moving)."""
        p = self.params
        client = world.client
        steps = max(1, int(round(p.release_interval / p.time_step)))
        client.setTimeStep(p.time_step)
        client.setGravity(0.0, 0.0, -9.81)
        try:
            for model in models:
                self._add(world, model, self._drop_pose(model, rng, self._boxes(world)))
                for _ in range(steps):
                    client.stepSimulation()
        finally:
            client.setGravity(0.0, 0.0, 0.0)
        return len(models) * steps * p.time_step

    def _packed_pose(self, world: Scene, model: ObjectModel, rng: np.random.Generator) -> PlacedObject | None:
        p = self.params
        for _ in range(p.packed_tries):
            xy = np.asarray(p.centre) + rng.uniform(-p.packed_half_size, p.packed_half_size, size=2)
            pose = resting_pose(model, rng, position_xy=xy, xy_range=0.0, stable_pose="upright")
            pose[2, 3] += 0.001  # released just above the table
            placed = self._add(world, model, pose)
            others = [o for o in world.objects if o is not placed]
            if not any(world.client.getClosestPoints(placed.body_id, o.body_id, p.packed_gap) for o in others):
                return placed
            world.remove_object(placed)
        return None

    def pour(self, seed: int) -> PileRound:
        """A new round: the previous round's objects leave the scene, N new ones are poured or packed."""
        t0 = time.perf_counter()
        p = self.params
        rng = np.random.default_rng(int(seed))
        chosen = [self.pool[i] for i in rng.choice(len(self.pool), p.num_objects, replace=False)]
        self.clear()
        record = PileRound(int(seed), p.layout, tuple(m.name for m in chosen), [])
        world = self._world()
        try:
            removed: list[str] = []
            if p.layout == "pile":
                record.pour_time = self._pour_stream(world, chosen, rng)
            else:
                for model in chosen:
                    if self._packed_pose(world, model, rng) is None:
                        removed.append(model.name)
            self._settle_round(world, rng, record)
            record.removed = removed + record.removed
            for placed in world.objects:
                record.objects.append(self.scene.add_object_at_pose(placed.model, placed.pose))
        finally:
            world.clear()
        record.seconds = time.perf_counter() - t0
        self.round = record
        return record

    @staticmethod
    def _record(record: PileRound, result: SettleResult) -> None:
        if record.phases:
            record.redrop_time += result.time
        else:
            record.settle_time = result.time
        record.phases += 1
        record.at_rest, record.max_penetration = result.at_rest, result.max_penetration

    def _settle_round(self, world: Scene, rng: np.random.Generator, record: PileRound) -> None:
        """Settle; drop again (or leave out) what left the workspace; repeat until none did."""
        p = self.params
        while True:
            result = self._settle(world)
            self._record(record, result)
            out = [o for o in world.objects if o in result.escaped or not self._in_workspace(o.pose, o.model)]
            if not out:
                return
            for placed in out:
                world.remove_object(placed)
            boxes = self._boxes(world)
            for placed in out:
                name = placed.model.name
                count = record.redropped.get(name, 0)
                if count >= p.redrops:
                    record.removed.append(name)
                    continue
                record.redropped[name] = count + 1
                self._add(world, placed.model, self._drop_pose(placed.model, rng, boxes))

    # -- removing ----------------------------------------------------------------------------
    def remove(self, obj: PlacedObject | int, settle: bool = True) -> PlacedObject:
        """Take a pile object out of the scene (after a successful grasp lifted it): a
        :class:`PlacedObject` or its body id (e.g. :attr:`GraspOutcome.held`). With ``settle``
        the rest of the pile then settles again; objects that leave the workspace doing so are
        taken out too and recorded in :attr:`PileRound.lost`. Returns the removed object."""
        if self.round is None:
            raise ValueError("no pile: call pour() first")
        placed = self._find(obj)
        self.scene.remove_object(placed)
        self.round.objects.remove(placed)
        self.round.grasped.append(placed.model.name)
        if settle and self.round.objects:
            self.resettle()
        return placed

    def _find(self, obj: PlacedObject | int) -> PlacedObject:
        assert self.round is not None  # remove() checked it
        for placed in self.round.objects:
            if placed is obj or (isinstance(obj, (int, np.integer)) and placed.body_id == int(obj)):
                return placed
        raise ValueError(f"{obj!r} is not an object of the current pile")

    def resettle(self) -> SettleResult:
        """Let the pile's objects settle from where they are (in the pile's world, as in :meth:`pour`)."""
        world = self._world()
        try:
            assert self.round is not None, "no pile: call pour() first"
            twins = [self._add(world, o.model, o.pose) for o in self.round.objects]
            result = self._settle(world)
            for original, twin in zip(list(self.round.objects), twins):
                if twin in result.escaped or not self._in_workspace(twin.pose, twin.model):
                    self.scene.remove_object(original)
                    self.round.objects.remove(original)
                    self.round.lost.append(original.model.name)
                else:
                    self.scene.move_object(original, twin.pose)
        finally:
            world.clear()
        return result

    def clear(self) -> None:
        """Take the current round's objects out of the scene."""
        if self.round is not None:
            for placed in self.round.objects:
                if placed in self.scene.objects:
                    self.scene.remove_object(placed)
            self.round.objects.clear()
