"""The controller's collision model of the robot: :class:`RobotCollisionModel`.

A MultibodyPlant + SceneGraph of the robot alone (by default one convex hull
per link), its considered geometry pairs with their Lipschitz levers and the
compiled separation bound's arrays (:attr:`RobotCollisionModel.pair_shapes`),
and its distance queries, answered as :class:`LinkPairDistances` (the closest
geometry pair of each link pair).
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common import MemoryFile
from pydrake.geometry import (
    Box,
    CollisionFilterDeclaration,
    Convex,
    Cylinder,
    GeometrySet,
    InMemoryMesh,
    ProximityProperties,
    Role,
    SceneGraph,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import Context, DiagramBuilder

from drake_skin.controller.jacobian_torque import forward_kinematics, kinematic_tree
from drake_skin.controller.self_collision.bounds import _separation_bound, no_pair_shapes
from drake_skin.controller.self_collision.config import (
    SelfCollisionConfig,
    _default_ignored_pairs,
    validate_self_collision_config,
)
from drake_skin.errors import ConfigError
from drake_skin.model import robot_model
from drake_skin.resources import built_from_files
from drake_skin.signals import ARM_JOINTS, NUM_ARM_JOINTS, NUM_ROBOT_DOFS


@dataclass
class LinkPairDistances:
    """The closest geometry pair of each link pair within range (P pairs).

    Points are in their link's frame; ``normal`` is Drake's ``nhat_BA_W``, the
    unit direction from B toward A in the world; ``rotation_a`` / ``rotation_b``
    the link orientations ``R_WA`` / ``R_WB``.
    """

    link_a: np.ndarray  # (P,) int: index into RobotCollisionModel.body_names
    link_b: np.ndarray  # (P,) int
    distance: np.ndarray  # (P,) signed distance [m] (< 0: penetration)
    point_a: np.ndarray  # (P, 3) witness point on A, A's frame
    point_b: np.ndarray  # (P, 3) witness point on B, B's frame
    normal: np.ndarray  # (P, 3) nhat_BA_W: unit direction from B toward A, world
    rotation_a: np.ndarray  # (P, 3, 3) R_WA
    rotation_b: np.ndarray  # (P, 3, 3) R_WB

    @classmethod
    def empty(cls) -> "LinkPairDistances":
        z3 = np.zeros((0, 3))
        return cls(np.zeros(0, int), np.zeros(0, int), np.zeros(0), z3, z3.copy(), z3.copy(),
                   np.zeros((0, 3, 3)), np.zeros((0, 3, 3)))


def closest_per_link_pair(link_a: np.ndarray, link_b: np.ndarray,
                          distance: np.ndarray) -> np.ndarray:
    """Indices of the closest geometry pair of every unordered link pair.

    ``link_a``, ``link_b`` (P,) int: the links of each geometry pair;
    ``distance`` (P,).  Returns the indices (into P) of the minimum-distance
    entry of each distinct ``{link_a, link_b}``, ordered by link pair.
    """
    lo = np.minimum(link_a, link_b)
    hi = np.maximum(link_a, link_b)
    order = np.lexsort((distance, hi, lo))
    key = lo[order] * (int(max(hi.max(initial=0), lo.max(initial=0))) + 1) + hi[order]
    first = np.ones(len(order), bool)
    first[1:] = key[1:] != key[:-1]
    return order[first]


def _shape_vertices(shape, segments: int = 48) -> np.ndarray:
    """(K, 3) points whose convex hull contains ``shape`` (in its own frame)."""
    if isinstance(shape, Box):
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
        return corners * (0.5 * shape.size())
    if isinstance(shape, Cylinder):
        # A circumscribed polygon, so the hull contains the cylinder.
        angle = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
        radius = shape.radius() / np.cos(np.pi / segments)
        ring = np.column_stack([radius * np.cos(angle), radius * np.sin(angle)])
        half = 0.5 * shape.length()
        return np.vstack([np.column_stack([ring, np.full(segments, z)]) for z in (-half, half)])
    if isinstance(shape, Sphere):
        return _shape_vertices(Box(*(2.0 * shape.radius(),) * 3))
    if isinstance(shape, Convex):
        hull = shape.GetConvexHull()
        return np.array([hull.vertex(i) for i in range(hull.num_vertices())])
    raise ValueError("self-collision link hulls: unsupported collision shape "
                     f"{type(shape).__name__}")


def link_hull_vertices(model_file: str | Path | None = None) -> dict[str, np.ndarray]:
    """Per robot body with proximity geometry: the vertices (K, 3), in the body frame,
    whose convex hull contains all of the body's collision geometry."""
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
    instance = robot_model.add_robot(plant, model_file=model_file, couple_fingers=False)
    inspector = scene_graph.model_inspector()
    points: dict[str, list[np.ndarray]] = {}
    for g in inspector.GetAllGeometryIds(Role.kProximity):
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(g))
        if body.model_instance() != instance:
            continue
        X_BG = inspector.GetPoseInFrame(g)
        v = _shape_vertices(inspector.GetShape(g))
        points.setdefault(body.name(), []).append(v @ X_BG.rotation().matrix().T
                                                  + X_BG.translation())
    return {name: np.vstack(v) for name, v in points.items()}


def _hull_shape(vertices: np.ndarray, name: str) -> Convex:
    obj = "".join(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in vertices)
    return Convex(InMemoryMesh(mesh_file=MemoryFile(obj, ".obj", f"{name}_hull.obj")))


class RobotCollisionModel:
    """The controller's own MultibodyPlant + SceneGraph of the robot, for self-distances.

    One Diagram, built once from the robot's SDF (robot only: no obstacles, no
    hand); each user creates its own context with :meth:`create_context` and
    sets q on it.  Robot bodies carrying proximity geometry are the link set
    (``body_names``, base to tip); ``ignored_pairs`` are excluded from every
    query by a collision filter on the model.

    With ``link_hulls`` (the default) each link's collision geometry -- its core
    and its skin patches -- is replaced by one convex hull of all of it
    (cylinders by a circumscribed 48-gon).  Every link of this robot is convex
    as a whole, so the hull *is* the link's outer surface (distances agree with
    the detailed model to 0.1 mm at every pose checked, never larger) and a
    query costs 15-35 µs instead of 35-370 µs (12 geometries instead of 57).
    """

    def __init__(self, model_file: str | Path | None = None, *,
                 ignored_pairs: list[list[str]] | None = None, link_hulls: bool = True):
        builder = DiagramBuilder()
        if link_hulls:
            hulls = link_hull_vertices(model_file)
            # Parsed without a SceneGraph: no geometry; then one hull per link.
            plant = builder.AddSystem(MultibodyPlant(time_step=0.0))
            scene_graph = builder.AddSystem(SceneGraph())
            instance = robot_model.add_robot(plant, model_file=model_file, couple_fingers=False)
            plant.RegisterAsSourceForSceneGraph(scene_graph)
            for name, vertices in hulls.items():
                plant.RegisterCollisionGeometry(plant.GetBodyByName(name, instance),
                                                RigidTransform(), _hull_shape(vertices, name),
                                                f"{name}_hull", ProximityProperties())
            plant.Finalize()
            builder.Connect(plant.get_geometry_pose_output_port(),
                            scene_graph.get_source_pose_port(plant.get_source_id()))
            builder.Connect(scene_graph.get_query_output_port(),
                            plant.get_geometry_query_input_port())
        else:
            # Continuous, contact-free plant: kinematics and geometry only.
            plant, scene_graph = AddMultibodyPlant(MultibodyPlantConfig(time_step=0.0), builder)
            instance = robot_model.add_robot(plant, model_file=model_file, couple_fingers=False)
            plant.Finalize()
        self.link_hulls = link_hulls
        #: proximity geometries queried (12 with link hulls, 57 detailed)
        self.num_geometries = 0
        inspector = scene_graph.model_inspector()
        gids = list(inspector.GetAllGeometryIds(Role.kProximity))
        bodies = {}  # body index -> body
        for g in gids:
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(g))
            if body.model_instance() == instance:
                bodies[body.index()] = body
        ordered = [bodies[i] for i in sorted(bodies)]
        self.body_names: tuple[str, ...] = tuple(b.name() for b in ordered)
        index = {b.index(): k for k, b in enumerate(ordered)}
        self._geometry: dict = {}  # GeometryId -> (link index, R_BG, p_BG)
        by_link: dict[str, list] = {name: [] for name in self.body_names}
        for g in gids:
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(g))
            if body.index() not in index:
                continue
            X_BG = inspector.GetPoseInFrame(g)
            self._geometry[g] = (index[body.index()], X_BG.rotation().matrix(),
                                 X_BG.translation())
            by_link[body.name()].append(g)
        self.num_geometries = len(self._geometry)
        for a, b in (ignored_pairs if ignored_pairs is not None else _default_ignored_pairs()):
            for name in (a, b):
                if name not in by_link:
                    raise ConfigError(f"no robot link {name!r} with collision geometry "
                                      f"(links: {', '.join(self.body_names)})",
                                      where="self_collision", field="ignored_pairs")
            scene_graph.collision_filter_manager().Apply(
                CollisionFilterDeclaration().ExcludeBetween(GeometrySet(by_link[a]),
                                                             GeometrySet(by_link[b])))
        self._frame_of_link = [plant.GetBodyFrameIdOrThrow(b.index()) for b in ordered]
        self._body_index_of_link = [b.index() for b in ordered]
        self.diagram = builder.Build()
        self.plant = plant
        self.scene_graph = scene_graph
        self.instance = instance
        self.num_positions = plant.num_positions(instance)
        if self.num_positions != NUM_ROBOT_DOFS:
            raise ValueError(f"the robot model has {self.num_positions} positions, "
                             f"expected {NUM_ROBOT_DOFS}")
        self.joint_reach = self._joint_reach()
        self._vertices_of_link = self._link_vertices(by_link, inspector)
        self._init_pairs()
        #: the compiled separation bound's model arrays (:func:`_separation_bound`):
        #: ``(ints, floats, pose, link_node, vertices, start, centroid, pair_links)``
        self.pair_shapes = self._pair_shapes()

    def _joint_reach(self) -> np.ndarray:
        """(8,) for each arm joint, the radius [m] around its origin that holds every
        geometry outboard of it (oriented bounding boxes at the straight arm, which
        maximises it for this in-line chain; + 10 %)."""
        context = self.create_context()
        query = self._query(context, np.zeros(self.num_positions))
        plant_context = self.plant.GetMyContextFromRoot(context)
        reach = np.zeros(NUM_ARM_JOINTS)
        for i, name in enumerate(ARM_JOINTS):
            joint = self.plant.GetJointByName(name, self.instance)
            origin = joint.frame_on_child().CalcPoseInWorld(plant_context).translation()
            outboard = set(self.plant.GetBodiesKinematicallyAffectedBy([joint.index()]))
            for g, (link, _, _) in self._geometry.items():
                if self._body_index_of_link[link] in outboard:
                    box = query.ComputeObbInWorld(g)
                    reach[i] = max(reach[i], np.linalg.norm(box.center() - origin)
                                   + np.linalg.norm(box.half_width()))
        return 1.1 * reach

    def _link_vertices(self, by_link: dict, inspector) -> list[np.ndarray]:
        """Per link, (K, 3) points in its frame whose convex hull holds its geometry."""
        vertices = []
        for name in self.body_names:
            points = []
            for g in by_link[name]:
                _, R_BG, p_BG = self._geometry[g]
                points.append(_shape_vertices(inspector.GetShape(g)) @ R_BG.T + p_BG)
            vertices.append(np.vstack(points))
        return vertices

    def _init_pairs(self) -> None:
        """The geometry pairs every query considers (Drake's own filters and
        ``ignored_pairs`` applied), in Drake's order, and their levers."""
        context = self.create_context()
        everything = self._query(context, np.zeros(self.num_positions)) \
            .ComputeSignedDistancePairwiseClosestPoints(math.inf)
        self.geometry_pairs = [(r.id_A, r.id_B) for r in everything]
        self._pair_of_geometries = {ids: k for k, ids in enumerate(self.geometry_pairs)}
        #: (G, 2) the two links of each considered geometry pair
        self.pair_links = np.array([[self._geometry[a][0], self._geometry[b][0]]
                                    for a, b in self.geometry_pairs], dtype=np.int64
                                   ).reshape(-1, 2)
        levers = self.link_levers()
        paths = self._joint_paths()
        self.pair_levers = np.zeros((len(self.geometry_pairs), self.num_positions))
        for k, (a, b) in enumerate(self.pair_links):
            # Relative to their common ancestor: joints proximal to both move
            # both rigidly and leave the distance unchanged.
            only_a, only_b = paths[a] - paths[b], paths[b] - paths[a]
            for j in only_a:
                self.pair_levers[k, j] = levers[a, j]
            for j in only_b:
                self.pair_levers[k, j] = levers[b, j]

    def _pair_shapes(self) -> tuple:
        """The links' kinematic tree (:func:`~drake_skin.controller.jacobian_torque.kinematic_tree`)
        with a pose work array, each link's node, hull vertices (body frame, link k's
        rows ``start[k]:start[k + 1]``) and centroid, and each pair's two links.
        The tree arrays are empty (no separation bound) when a joint on the way is
        not one the compiled kinematics knows."""
        tree = kinematic_tree(self.plant, self.instance, self.body_names)
        vertices = self._vertices_of_link
        start = np.concatenate([[0], np.cumsum([len(v) for v in vertices])]).astype(np.int64)
        centroid = np.array([v.mean(axis=0) for v in vertices], float).reshape(-1, 3)
        if tree is None:
            ints, floats, _, node = no_pair_shapes()[:4]
        else:
            ints, floats, node = tree.ints, tree.floats, tree.body_node
        return (ints, floats, np.zeros((len(ints), 18)), node,
                np.ascontiguousarray(np.vstack(vertices), dtype=float), start, centroid,
                np.ascontiguousarray(self.pair_links, dtype=np.int64))

    def separation_bounds(self, q: np.ndarray, normals: np.ndarray | None = None
                          ) -> np.ndarray:
        """(P,) the compiled lower bound of every considered pair's distance at the
        robot's positions q (:func:`_separation_bound`; ``normals`` (P, 3) each
        pair's normal in its first link's frame, as :attr:`PairDistanceCache.n_ref`,
        None: the centroid line alone); -inf without the compiled kinematics."""
        ints, floats, pose, node, vertices, start, centroid, pair_links = self.pair_shapes
        out = np.full(len(pair_links), -math.inf)
        if len(node):
            forward_kinematics(np.asarray(q, dtype=float), ints, floats, pose)
            if normals is None:
                normals = np.full((len(pair_links), 3), math.nan)
            for k, (a, b) in enumerate(pair_links):
                out[k] = _separation_bound(pose, node, vertices, start, centroid, a, b,
                                           np.ascontiguousarray(normals[k], dtype=float))
        return out

    def _joint_paths(self) -> list[set[int]]:
        """Per link, the positions (indices into q) of the joints between the world and it."""
        paths = []
        for k in self._body_index_of_link:
            path, body = set(), self.plant.get_body(k)
            while True:
                joint = self._inboard_joint(body)
                if joint is None:
                    break
                path.update(range(joint.position_start(),
                                  joint.position_start() + joint.num_positions()))
                body = joint.parent_body()
            paths.append(path)
        return paths

    def _inboard_joint(self, body):
        for j in self.plant.GetJointIndices(self.instance):
            joint = self.plant.get_joint(j)
            if joint.child_body().index() == body.index():
                return joint
        return None

    def link_levers(self) -> np.ndarray:
        """(L, n) a bound on how far any point of link L moves per unit of position n
        (per radian of a revolute joint, per metre of a prismatic one), over
        every configuration; 0 for the positions that do not move the link.

        A revolute joint moves a point by at most its distance from the joint's
        origin per radian; that distance is bounded by the triangle inequality
        along the chain of joint origins (fixed in each body; a prismatic joint
        on the way adds its largest travel + 1 cm) to the link's geometry
        vertices (their hull holds the geometry).  A prismatic joint moves every
        outboard point by exactly its travel.  So along the straight path
        between two configurations a point moves at most ``sum_n lever |dq_n|``.
        """
        levers = np.zeros((len(self.body_names), self.num_positions))
        for k, body_index in enumerate(self._body_index_of_link):
            body = self.plant.get_body(body_index)
            # (point in the current body's frame, accumulated distance bound)
            points = self._vertices_of_link[k]
            radius_extra = 0.0
            while True:
                joint = self._inboard_joint(body)
                if joint is None:
                    break
                p_CJc = joint.frame_on_child().GetFixedPoseInBodyFrame().translation()
                radius = float(np.max(np.linalg.norm(points - p_CJc, axis=1))) + radius_extra
                i = joint.position_start()
                if joint.num_positions() == 1:
                    if joint.type_name() == "revolute":
                        levers[k, i] = radius
                    elif joint.type_name() == "prismatic":
                        levers[k, i] = 1.0
                        lower, upper = joint.position_lower_limits()[0], \
                            joint.position_upper_limits()[0]
                        radius += max(abs(lower), abs(upper)) + 0.01
                    else:
                        raise ValueError(f"self-collision bound: unsupported joint "
                                         f"{joint.name()} ({joint.type_name()})")
                elif joint.type_name() == "weld":
                    radius += float(np.linalg.norm(joint.X_FM().translation()))
                else:
                    raise ValueError(f"self-collision bound: unsupported joint {joint.name()}")
                # Continue from the joint's origin on the parent (the child frame's
                # origin coincides with it, up to a prismatic joint's travel).
                p_PJp = joint.frame_on_parent().GetFixedPoseInBodyFrame().translation()
                points, radius_extra = p_PJp[None, :], radius
                body = joint.parent_body()
        return levers

    def create_context(self) -> Context:
        """A new context of the model's Diagram (owned by the caller)."""
        return self.diagram.CreateDefaultContext()

    def _query(self, context: Context, q: np.ndarray):
        plant_context = self.plant.GetMyMutableContextFromRoot(context)
        self.plant.SetPositions(plant_context, self.instance, q)
        sg_context = self.scene_graph.GetMyContextFromRoot(context)
        return self.scene_graph.get_query_output_port().Eval(sg_context)

    def min_distance(self, context: Context, q: np.ndarray, max_distance: float) -> float:
        """Smallest signed distance [m] between any two considered links at ``q``
        (the robot's 13 positions); ``inf`` when no pair is within ``max_distance``."""
        pairs = self._query(context, q).ComputeSignedDistancePairwiseClosestPoints(max_distance)
        return min((r.distance for r in pairs), default=math.inf)

    def link_pair_distances(self, context: Context, q: np.ndarray,
                            max_distance: float) -> LinkPairDistances:
        """The closest geometry pair of every link pair within ``max_distance`` at ``q``."""
        query = self._query(context, q)
        return self.link_pair_distances_of(
            query, query.ComputeSignedDistancePairwiseClosestPoints(max_distance))

    def link_pair_distances_of(self, query, pairs: list) -> LinkPairDistances:
        """:class:`LinkPairDistances` of Drake's ``SignedDistancePair`` results ``pairs``
        (from the query object ``query``)."""
        if not pairs:
            return LinkPairDistances.empty()
        geometry = self._geometry
        a_info = [geometry[r.id_A] for r in pairs]
        b_info = [geometry[r.id_B] for r in pairs]
        link_a = np.array([i[0] for i in a_info])
        link_b = np.array([i[0] for i in b_info])
        distance = np.array([r.distance for r in pairs])
        if len(pairs) > 1 and len({frozenset(k) for k in zip(link_a.tolist(), link_b.tolist(),
                                                               strict=True)}) < len(pairs):
            # Several geometry pairs of one link pair (the detailed model): the closest.
            keep = closest_per_link_pair(link_a, link_b, distance)
            pairs = [pairs[k] for k in keep]
            a_info = [a_info[k] for k in keep]
            b_info = [b_info[k] for k in keep]
            link_a, link_b, distance = link_a[keep], link_b[keep], distance[keep]
        # Witness points from the geometry frames G to the link frames B: R_BG p + p_BG.
        p_A = np.array([R @ r.p_ACa + p for (_, R, p), r in zip(a_info, pairs, strict=True)])
        p_B = np.array([R @ r.p_BCb + p for (_, R, p), r in zip(b_info, pairs, strict=True)])
        nhat = np.array([r.nhat_BA_W for r in pairs], dtype=float)
        poses = {link: query.GetPoseInWorld(self._frame_of_link[link])
                 for link in np.unique(np.concatenate([link_a, link_b]))}
        R_WA = np.array([poses[k].rotation().matrix() for k in link_a])
        R_WB = np.array([poses[k].rotation().matrix() for k in link_b])
        # Touching shapes may leave the normal undefined: use the witness points' line.
        bad = ~(np.abs(np.einsum("pi,pi->p", nhat, nhat) - 1.0) <= 1e-6)  # NaN is bad too
        for k in np.flatnonzero(bad):
            delta = poses[link_a[k]].multiply(p_A[k]) - poses[link_b[k]].multiply(p_B[k])
            norm = np.linalg.norm(delta)
            nhat[k] = delta / norm if norm > 1e-12 else np.nan
        return LinkPairDistances(link_a, link_b, distance, p_A, p_B, nhat, R_WA, R_WB)


def make_self_collision_model(model_file: str | Path | None,
                              config: SelfCollisionConfig) -> RobotCollisionModel:
    """The collision model both systems share (the robot SDF, ``config.ignored_pairs``).

    Its users make their own contexts, so one model serves every controller
    built from the same, unchanged robot file and settings."""
    validate_self_collision_config(config)
    pairs = config.ignored_pairs
    model_path = Path(model_file) if model_file is not None else robot_model.default_model_path()
    key = (None if pairs is None else tuple(tuple(p) for p in pairs), config.link_hulls)
    return built_from_files(
        lambda: RobotCollisionModel(model_path, ignored_pairs=pairs,
                                    link_hulls=config.link_hulls),
        (model_path,), key=key)


__all__ = ["LinkPairDistances", "RobotCollisionModel", "closest_per_link_pair",
           "link_hull_vertices", "make_self_collision_model"]
