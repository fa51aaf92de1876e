"""The environment model: touched surface points with normals, triangulated (paper 4.3).

In *Exploration* mode the robot seeks contact and "inserts vertices into a 3D
surface representation"; in *Obstacle Detection* mode every collision point goes
in too.  A vertex is a contact point in the **world** frame with the
environment's outward surface normal there (the opposite of the skin
segment's outward normal: the surface faces the robot).

Representation (:class:`EnvironmentModel`):

- **vertices** with normals, the time and the source ("explore", "collision")
  of each.  A new vertex closer than ``min_spacing`` to a vertex of its patch
  is dropped (a held contact reports the same spot every tick).
- **patches**: planar clusters, grown incrementally.  A vertex joins the patch
  whose plane it lies on (distance ``<= plane_distance``) with a normal within
  ``normal_angle_deg`` of the patch normal, preferring the nearest plane; else
  it starts a new patch.  A patch's plane is the running mean of its normals
  and the mean offset ``n . p`` of its points.
- **triangles**: per patch, a 2-D Delaunay triangulation
  (``scipy.spatial.Delaunay``) of the vertices projected onto the patch plane;
  triangles with an edge longer than ``max_edge`` are dropped (they would
  bridge unexplored space), and every triangle is wound counter-clockwise seen
  from outside (its right-hand normal agrees with the patch normal).  Only the
  patches that changed are re-triangulated, lazily, on :meth:`to_triangles`.
  A patch with fewer than three non-collinear vertices has no triangles (its
  vertices are still exported).

Plane-wise triangulation fits the boxes, walls and tables the robot meets; a
curved object becomes a set of small facets (lower ``normal_angle_deg``).

Export: :meth:`EnvironmentModel.write_ply` writes an ASCII PLY (vertex
position and normal, faces as vertex-index lists); :func:`read_ply` reads such
a file back.  :class:`EnvironmentModelSystem` keeps the model in a Drake
diagram (a stage: abstract state, fed by recorded world contacts); export the
file after the simulation, from its ``environment.model`` output.
The settings are :class:`~drake_skin.controller.autonomy.config.EnvironmentModelConfig`.
"""

import math
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from drake_skin.checks import check_config
from drake_skin.controller.autonomy.config import EnvironmentModelConfig
from drake_skin.controller.stage import UNCHANGED, Input, Output, Stage, Var
from drake_skin.signals import PORT_ENVIRONMENT_MODEL, PORT_RECORDED_CONTACTS


class WorldContact(NamedTuple):
    """One recorded contact with the environment, in the world frame."""

    time: float  # [s]
    segment: int  # skin segment id
    point: tuple[float, float, float]  # contact point [m], world
    normal: tuple[float, float, float]  # the environment's outward unit normal, world
    pressure: float  # [N]
    source: str  # "explore" or "collision"


@dataclass
class Patch:
    """A planar cluster of vertices."""

    normal_sum: np.ndarray  # (3,) sum of the member normals
    offset_sum: float  # sum of n_member . p over members (along the current normal)
    members: list[int]

    @property
    def normal(self) -> np.ndarray:
        return self.normal_sum / max(np.linalg.norm(self.normal_sum), 1e-12)

    @property
    def offset(self) -> float:
        return self.offset_sum / max(len(self.members), 1)


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors (u, v) with (u, v, normal) right-handed and orthonormal."""
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(helper, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def triangulate_plane(points: np.ndarray, normal: np.ndarray, max_edge: float, *,
                      min_height: float = 0.001, max_tilt_deg: float = 30.0) -> np.ndarray:
    """Delaunay triangles (M, 3) of points (K, 3) near one plane, as indices into ``points``.

    Points are projected onto the plane with the given normal; triangles with
    an edge longer than ``max_edge`` [m] (in 3-D) are dropped, and so are
    slivers: a smallest altitude below ``min_height`` [m] (three points of one
    traced line) or a normal more than ``max_tilt_deg`` off ``normal`` (the
    normal of a sliver is mostly noise).  Every triangle is wound so that its
    right-hand normal points along ``normal``.  Fewer than three points, or
    (nearly) collinear ones, give no triangles.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) < 3:
        return np.zeros((0, 3), int)
    u, v = plane_basis(normal)
    flat = np.column_stack([points @ u, points @ v])
    spread = flat - flat.mean(axis=0)
    if np.linalg.svd(spread, compute_uv=False)[-1] < 1e-6 * max(1.0, np.abs(spread).max()):
        return np.zeros((0, 3), int)  # collinear: no area to triangulate
    from scipy.spatial import Delaunay, QhullError

    try:
        simplices = Delaunay(flat).simplices
    except QhullError:
        return np.zeros((0, 3), int)
    a, b, c = (points[simplices[:, k]] for k in range(3))
    edges = np.stack([np.linalg.norm(b - a, axis=1), np.linalg.norm(c - b, axis=1),
                      np.linalg.norm(a - c, axis=1)], axis=1)
    cross = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cross, axis=1)  # twice the area
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    along = np.einsum("ij,j->i", cross, n)
    keep = ((edges.max(axis=1) <= max_edge) & (area2 >= min_height * edges.max(axis=1))
            & (np.abs(along) >= math.cos(math.radians(max_tilt_deg)) * area2))
    faces = simplices[keep].astype(int)
    flip = along[keep] < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


class EnvironmentModel:
    """Vertices with normals, grouped into planar patches and triangulated on demand."""

    def __init__(self, config: EnvironmentModelConfig | None = None):
        self.config = config or EnvironmentModelConfig()
        self._points: list[np.ndarray] = []
        self._normals: list[np.ndarray] = []
        self._times: list[float] = []
        self._sources: list[str] = []
        self._patch_of: list[int] = []
        self.patches: list[Patch] = []
        self._faces: dict[int, np.ndarray] = {}  # patch index -> faces (global vertex indices)
        self._dirty: set[int] = set()
        self._cos_angle = math.cos(math.radians(self.config.normal_angle_deg))

    # ---- contents

    @property
    def num_vertices(self) -> int:
        return len(self._points)

    @property
    def vertices(self) -> np.ndarray:
        """(V, 3) vertex positions [m], world."""
        return np.array(self._points, float).reshape(-1, 3)

    @property
    def normals(self) -> np.ndarray:
        """(V, 3) unit normals (the environment's outward normal), world."""
        return np.array(self._normals, float).reshape(-1, 3)

    @property
    def sources(self) -> tuple[str, ...]:
        return tuple(self._sources)

    @property
    def patch_of(self) -> np.ndarray:
        """(V,) patch index of every vertex."""
        return np.array(self._patch_of, int)

    # ---- insertion

    def insert(self, point, normal, *, time: float = 0.0, source: str = "") -> int | None:
        """Insert one vertex; returns its index, or None if it was too close to one."""
        p = np.asarray(point, float).reshape(3)
        n = np.asarray(normal, float).reshape(3)
        norm = np.linalg.norm(n)
        if not (np.isfinite(p).all() and np.isfinite(n).all() and norm > 1e-9):
            return None
        n = n / norm
        k = self._find_patch(p, n)
        if k is not None:
            members = self.patches[k].members
            pts = np.array([self._points[i] for i in members])
            if np.min(np.linalg.norm(pts - p, axis=1)) < self.config.min_spacing:
                return None
        index = len(self._points)
        self._points.append(p)
        self._normals.append(n)
        self._times.append(float(time))
        self._sources.append(str(source))
        if k is None:
            k = len(self.patches)
            self.patches.append(Patch(np.zeros(3), 0.0, []))
        patch = self.patches[k]
        patch.members.append(index)
        patch.normal_sum = patch.normal_sum + n
        # Re-derive the offset along the updated normal (exact, patches are small).
        pts = np.array([self._points[i] for i in patch.members])
        patch.offset_sum = float(np.sum(pts @ patch.normal))
        self._patch_of.append(k)
        self._dirty.add(k)
        return index

    def insert_contacts(self, contacts) -> int:
        """Insert :class:`WorldContact` records; returns how many became vertices."""
        added = 0
        for c in contacts:
            added += self.insert(c.point, c.normal, time=c.time, source=c.source) is not None
        return added

    def _find_patch(self, p: np.ndarray, n: np.ndarray) -> int | None:
        best, best_distance = None, math.inf
        for k, patch in enumerate(self.patches):
            normal = patch.normal
            if float(normal @ n) < self._cos_angle:
                continue
            distance = abs(float(normal @ p) - patch.offset)
            if distance <= self.config.plane_distance and distance < best_distance:
                best, best_distance = k, distance
        return best

    # ---- surface

    def to_triangles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(vertices (V, 3), faces (F, 3) int, normals (V, 3))`` of the whole model.

        Faces index into ``vertices``; each is wound counter-clockwise seen from
        outside the environment (right-hand normal along the surface normal).
        """
        for k in sorted(self._dirty):
            patch = self.patches[k]
            members = np.array(patch.members, int)
            local = triangulate_plane(np.array([self._points[i] for i in members]),
                                      patch.normal, self.config.max_edge,
                                      min_height=self.config.min_triangle_height,
                                      max_tilt_deg=self.config.normal_angle_deg)
            self._faces[k] = members[local] if len(local) else np.zeros((0, 3), int)
        self._dirty.clear()
        faces = [self._faces[k] for k in sorted(self._faces) if len(self._faces[k])]
        all_faces = np.concatenate(faces) if faces else np.zeros((0, 3), int)
        return self.vertices, all_faces, self.normals

    def copy(self) -> "EnvironmentModel":
        """An independent copy.

        The vertex arrays and the triangulated faces are shared (the model only
        ever appends or replaces them, never modifies one in place); the lists,
        the patches and the bookkeeping are copied.
        """
        other = object.__new__(EnvironmentModel)
        other.__dict__.update(self.__dict__)
        other._points, other._normals = list(self._points), list(self._normals)
        other._times, other._sources = list(self._times), list(self._sources)
        other._patch_of = list(self._patch_of)
        other.patches = [Patch(p.normal_sum, p.offset_sum, list(p.members))
                         for p in self.patches]
        other._faces, other._dirty = dict(self._faces), set(self._dirty)
        return other

    def __deepcopy__(self, memo) -> "EnvironmentModel":
        return self.copy()

    # ---- export

    def to_ply_string(self, *, comment: str = "drake_skin environment model") -> str:
        """The model as an ASCII PLY document (vertices with normals, triangle faces)."""
        vertices, faces, normals = self.to_triangles()
        return ply_string(vertices, normals, faces, comment=comment)

    def write_ply(self, path: str | Path, **kwargs) -> Path:
        """Write :meth:`to_ply_string` to ``path`` (parents created); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_ply_string(**kwargs), encoding="ascii")
        return path


def ply_string(vertices: np.ndarray, normals: np.ndarray, faces: np.ndarray, *,
               comment: str = "") -> str:
    """An ASCII PLY 1.0 document: ``vertex`` (x y z nx ny nz float) and ``face``
    (``vertex_indices``: list of uchar count, int indices)."""
    vertices = np.asarray(vertices, float).reshape(-1, 3)
    normals = np.asarray(normals, float).reshape(-1, 3)
    faces = np.asarray(faces, int).reshape(-1, 3)
    if len(normals) != len(vertices):
        raise ValueError(f"need one normal per vertex, got {len(normals)} for {len(vertices)}")
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError("a face indexes a vertex that does not exist")
    lines = ["ply", "format ascii 1.0"]
    lines += [f"comment {line}" for line in comment.splitlines() if line]
    lines += [f"element vertex {len(vertices)}",
              "property float x", "property float y", "property float z",
              "property float nx", "property float ny", "property float nz",
              f"element face {len(faces)}", "property list uchar int vertex_indices",
              "end_header"]
    lines += [" ".join(f"{x:.6g}" for x in (*p, *n)) for p, n in zip(vertices, normals,
                                                                        strict=True)]
    lines += [f"3 {a} {b} {c}" for a, b, c in faces]
    return "\n".join(lines) + "\n"


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read an ASCII PLY with ``x y z`` (and optionally ``nx ny nz``) vertices and
    polygon faces; returns ``(vertices (V, 3), normals (V, 3) or empty, faces)``.

    Polygons with more than three vertices are fanned into triangles.  Raises
    ``ValueError`` on anything else (binary PLY, a missing element, bad counts).
    """
    text = Path(path).read_text(encoding="ascii").splitlines()
    if not text or text[0].strip() != "ply":
        raise ValueError(f"{path}: not a PLY file")
    elements: list[tuple[str, int, list[str]]] = []
    line_no = 1
    while line_no < len(text):
        words = text[line_no].split()
        line_no += 1
        if not words or words[0] == "comment":
            continue
        if words[0] == "format" and words[1:2] != ["ascii"]:
            raise ValueError(f"{path}: only ASCII PLY is supported (got {' '.join(words)})")
        if words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            elements[-1][2].append(words[-1])
        elif words[0] == "end_header":
            break
    body = text[line_no:]
    vertices = normals = faces = None
    for name, count, props in elements:
        rows, body = body[:count], body[count:]
        if len(rows) != count:
            raise ValueError(f"{path}: element {name} needs {count} lines, got {len(rows)}")
        if name == "vertex":
            table = np.array([[float(x) for x in row.split()] for row in rows],
                             float).reshape(count, len(props))
            vertices = table[:, [props.index(k) for k in ("x", "y", "z")]]
            normals = (table[:, [props.index(k) for k in ("nx", "ny", "nz")]]
                       if {"nx", "ny", "nz"} <= set(props) else np.zeros((0, 3)))
        elif name == "face":
            tris = []
            for row in rows:
                values = [int(x) for x in row.split()]
                k, idx = values[0], values[1:]
                if len(idx) != k or k < 3:
                    raise ValueError(f"{path}: bad face line {row!r}")
                tris += [(idx[0], idx[j], idx[j + 1]) for j in range(1, k - 1)]
            faces = np.array(tris, int).reshape(-1, 3)
    if vertices is None:
        raise ValueError(f"{path}: no vertex element")
    faces = np.zeros((0, 3), int) if faces is None else faces
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise ValueError(f"{path}: a face indexes a vertex that does not exist")
    return vertices, normals, faces


# --------------------------------------------------------------------------- system


class _ModelState:
    """The stage's state: the model and how many records it has taken in.

    Copy-on-write: the stage never modifies one stored in a context (it inserts
    into a copy), so Drake's copies of the abstract state share it.
    """

    def __init__(self, model: EnvironmentModel, consumed: int = 0):
        self.model, self.consumed = model, consumed

    def __deepcopy__(self, memo):
        return self


class EnvironmentModelSystem(Stage):
    """Keeps an :class:`EnvironmentModel` fed by the recorded world contacts.

    .. code-block:: text

                                   ┌────────────────────────┐
      autonomy.recorded_contacts ─►│ EnvironmentModelSystem ├─► environment.model
                                   └────────────────────────┘

    - ``autonomy.recorded_contacts``: abstract ``tuple[WorldContact, ...]``, the
      cumulative record (new entries are appended; the stage remembers how
      many it has inserted).
    - ``environment.model``: the :class:`EnvironmentModel` (from state; call
      ``to_triangles()`` on it, do not modify it).

    State: ``model``, an object holding the :class:`EnvironmentModel` (``.model``)
    and how many records it has taken in (``.consumed``), replaced when a new
    record comes in; a periodic unrestricted update every
    ``config.update_period``.
    """

    name = "environment_model"

    def __init__(self, config: EnvironmentModelConfig | None = None):
        self.config = config = config or EnvironmentModelConfig()
        check_config(config, where="autonomy.environment")
        self.period = config.update_period
        self.inputs = (Input(PORT_RECORDED_CONTACTS, model=()),)
        self.state = (Var("model", self.initial_state()),)
        self.outputs = (Output(PORT_ENVIRONMENT_MODEL, model=self.empty_model,
                               calc=lambda state, inputs, out: state["model"].model),)

    def update(self, t, state, inputs):
        new = self.step(state["model"], inputs[PORT_RECORDED_CONTACTS])
        if new is None:
            return UNCHANGED
        state["model"] = new
        return None

    def initial_state(self) -> _ModelState:
        """The state before any record: an empty model."""
        return _ModelState(self.empty_model())

    def empty_model(self) -> EnvironmentModel:
        return EnvironmentModel(self.config)

    def step(self, current: _ModelState, records) -> _ModelState | None:
        """The state after taking in the new ``records`` (None: none is new)."""
        if len(records) <= current.consumed:
            return None
        new = _ModelState(current.model.copy(), current.consumed)
        new.model.insert_contacts(records[new.consumed:])
        new.consumed = len(records)
        return new


__all__ = [
    "PORT_ENVIRONMENT_MODEL", "PORT_RECORDED_CONTACTS", "EnvironmentModel",
    "EnvironmentModelSystem", "Patch", "WorldContact",
    "plane_basis", "ply_string", "read_ply", "triangulate_plane",
]
