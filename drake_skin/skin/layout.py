"""Skin layout: the 45 segments, where they sit, and their calibration.

CONTRACT (fixed; the loader and validation below fill it in):

``SkinLayout`` is an immutable bundle of per-segment numpy arrays in layout
order (N segments).  Every stage reads these attributes and nothing else:

- ``ids``       (N,) int    unique segment id
- ``can_ids``   (N,) int    unique 11-bit CAN arbitration id
- ``links``     tuple[str]  name of the body (in model instance ``robot``) each sits on
- ``geometry_names`` tuple[str] name of the segment's collision geometry on that body
- ``corners``   (N, 4, 3)   s1..s4 in the link frame [m], corner map of docs/errata.md
- ``normals``   (N, 4, 3)   outward unit normals n1..n4 at the corners, link frame
- ``bulge``     (N, 2)      height [m] of a curved patch above its bilinear chord
                            surface at mid-span along lambda and alpha (0 = flat)
- ``voltages``  (N, 4, 2)   voltage quad v1..v4 [V] (nominal or calibrated)
- ``k_press``   (N,)        pressure gain [N/V]: p = k_press * max(0, u_p - tare)
- ``tare``      (N,)        zero-pressure baseline [V] of the pressure channel
- ``source``    str         the file it came from (for error messages)

The file (``models/skin/layout.yaml``; the calibration writes the same schema)::

    segments:
      - id: 12                # unique, > 0
        can_id: 0x10c         # unique, 11-bit
        link: arm_link3       # body in model instance "robot"
        geometry: skin_12     # its collision geometry on that body
        corners: [[x, y, z], [..], [..], [..]]   # s1..s4 [m], link frame
        normals: [[..], [..], [..], [..]]        # n1..n4, outward unit vectors
        bulge: [0.0175, 0.0]  # [h_lambda, h_alpha] [m]
        voltages: [[0.3, 0.3], [0.3, 4.7], [4.7, 4.7], [4.7, 0.3]]  # v1..v4 [V]
        k_press: 10.0         # [N/V], > 0
        tare: 0.0             # [V] (optional, default 0)

Conventions checked on load:

- Corner map (λ, α) = (0,0) → s1, (0,1) → s2, (1,1) → s3, (1,0) → s4.  The
  corners are *oriented*: the patch normal ``(s3 − s1) × (s2 − s4)`` (the
  direction of ∂S/∂λ × ∂S/∂α) points outward, and every corner normal must
  agree with it (``n_i · N > 0``), else the normal "points inward".
- The patch surface is ``S(λ, α) = bilinear(s) + (4h_λ λ(1−λ) + 4h_α α(1−α)) n̂(λ, α)``
  with ``n̂`` the normalised bilinear blend of the corner normals.
- Normals are unit within 1e-3; voltage quads strictly convex
  (:func:`drake_skin.skin.segments.check_quads`); ``k_press > 0``; ids and CAN ids
  unique; CAN ids in 0..0x7FF; every number finite.

Every violation raises :class:`~drake_skin.errors.ConfigError` (or its subclass
:class:`~drake_skin.errors.CalibrationError` for voltages, gains and tare) naming
the file, the segment id and the field, e.g.
``layout.yaml: segment 12: normals: n2 is not unit length (|n2| = 0.7)``.

:func:`validate_against_plant` checks a layout against a finalized plant: links
exist in instance ``robot``, each geometry exists on its link, corners lie on the
segment geometry's surface within 1 mm and normals point out of it.
"""

import hashlib
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load_file, yaml_load_typed

from drake_skin.errors import CalibrationError, ConfigError, config_error_from, first_line
from drake_skin.resources import built_from_files, model_path
from drake_skin.signals import ROBOT_INSTANCE

__all__ = [
    "CORNER_TOLERANCE",
    "NORMAL_TOLERANCE",
    "SegmentConfig",
    "SkinLayout",
    "SkinLayoutConfig",
    "default_layout_path",
    "load_skin_layout",
    "save_skin_layout",
    "segment_geometry_ids",
    "skin_layout_from_config",
    "skin_layout_to_config",
    "skin_layout_to_yaml",
    "validate_against_plant",
    "validate_skin_layout",
]

#: Largest allowed distance [m] of a corner from its segment geometry's surface.
CORNER_TOLERANCE = 1e-3
#: Largest allowed deviation of a normal's length from 1.
NORMAL_TOLERANCE = 1e-3
#: (lambda, alpha) where validate_against_plant checks the patch surface (with its bulge).
_SAMPLES = np.array([[0.5, 0.5], [0.5, 0.0], [0.0, 0.5], [1.0, 0.5], [0.5, 1.0],
                     [0.25, 0.25], [0.75, 0.75]])
#: Largest CAN arbitration id of a standard (11-bit) frame.
MAX_CAN_ID = 0x7FF


@dataclass(frozen=True, eq=False)
class SkinLayout:
    ids: np.ndarray
    can_ids: np.ndarray
    links: tuple[str, ...]
    geometry_names: tuple[str, ...]
    corners: np.ndarray
    normals: np.ndarray
    bulge: np.ndarray
    voltages: np.ndarray
    k_press: np.ndarray
    tare: np.ndarray
    source: str = "<memory>"

    @property
    def num_segments(self) -> int:
        return len(self.ids)

    @property
    def link_names(self) -> tuple[str, ...]:
        """Distinct skin-carrying links, in order of first appearance."""
        return tuple(dict.fromkeys(self.links))

    def fingerprint(self) -> str:
        """A digest of the layout's content (not its source): equal for equal layouts."""
        digest = hashlib.sha256(repr((self.links, self.geometry_names)).encode())
        for name in ("ids", "can_ids", "corners", "normals", "bulge", "voltages", "k_press",
                     "tare"):
            a = np.ascontiguousarray(getattr(self, name))
            digest.update(f"{name}{a.dtype}{a.shape}".encode())
            digest.update(a.tobytes())
        return digest.hexdigest()

    def index_of_id(self, segment_id: int) -> int:
        """Layout index of a segment id (ValueError if unknown)."""
        hits = np.flatnonzero(self.ids == segment_id)
        if len(hits) != 1:
            raise ValueError(f"{self.source}: no segment with id {segment_id}")
        return int(hits[0])


# --------------------------------------------------------------------------- file schema


@dataclass
class SegmentConfig:
    """One segment as written in the layout file (see the module docstring).

    Fields that default to None are required: the loader reports them missing.
    """

    # Unique segment id (> 0); the CAN frames and the alphabet name segments by it.
    id: int | None = None
    # Unique 11-bit CAN arbitration id of the segment's frames (0..0x7FF).
    can_id: int | None = None
    # Body (in model instance "robot") that carries the segment.
    link: str | None = None
    # Name of the segment's collision geometry on that body.
    geometry: str | None = None
    # Corners s1..s4 [m] in the link frame, on the outer foam surface: 4 x [x, y, z].
    corners: list[list[float]] | None = None
    # Outward unit surface normals n1..n4 at the corners, link frame: 4 x [x, y, z].
    normals: list[list[float]] | None = None
    # [h_lambda, h_alpha]: height [m] of the patch above its bilinear chord surface
    # at mid-span along lambda and alpha (R (1 - cos(theta/2)) for a cylinder
    # sector of angle theta; 0 for a flat patch).
    bulge: list[float] = field(default_factory=lambda: [0.0, 0.0])
    # Voltage quad v1..v4 [V] (nominal or calibrated): 4 x [u_1, u_2].
    voltages: list[list[float]] | None = None
    # Pressure gain [N/V]: p = k_press * max(0, u_p - tare).  Must be > 0.
    k_press: float | None = None
    # Zero-pressure baseline [V] of the pressure channel.
    tare: float = 0.0


@dataclass
class SkinLayoutConfig:
    """The layout file: the segments in layout order."""

    # Every segment of the skin, in layout order (the order of all per-segment arrays).
    segments: list[SegmentConfig] = field(default_factory=list)


_SEGMENT_FIELDS = tuple(f.name for f in fields(SegmentConfig))
_SHAPES = {"corners": (4, 3), "normals": (4, 3), "bulge": (2,), "voltages": (4, 2)}


def default_layout_path() -> Path:
    """The bundled 45-segment layout, ``models/skin/layout.yaml``."""
    return model_path("skin", "layout.yaml")


def _item(segment_id, index: int) -> str:
    return f"segment {segment_id}" if segment_id is not None else f"segment #{index + 1}"


def _check_raw(raw, where: str) -> None:
    """Structure checks on the untyped YAML, so errors can name the segment."""
    if not isinstance(raw, dict):
        raise ConfigError("expected a mapping with key 'segments'", where=where)
    for key in raw:
        if key != "segments":
            raise ConfigError("unknown field", where=where, field=str(key))
    segments = raw.get("segments")
    if not isinstance(segments, list) or not segments:
        raise ConfigError("must be a non-empty list of segments", where=where, field="segments")
    for index, seg in enumerate(segments):
        if not isinstance(seg, dict):
            raise ConfigError("a segment must be a mapping", where=where,
                              item=_item(None, index))
        item = _item(seg.get("id"), index)
        for key in seg:
            if key not in _SEGMENT_FIELDS:
                raise ConfigError(f"unknown field (known: {', '.join(_SEGMENT_FIELDS)})",
                                  where=where, item=item, field=str(key))


def load_skin_layout(path: str | Path | None = None) -> SkinLayout:
    """Load and validate a layout file (default: the bundled one)."""
    path = Path(path) if path is not None else default_layout_path()
    where = str(path)
    if not path.is_file():
        raise ConfigError("no such file", where=where)

    def read() -> SkinLayout:
        try:
            cfg = yaml_load_typed(schema=SkinLayoutConfig, filename=where)
        except Exception as e:  # the parser's and the typed loader's own error types
            _explain_load_error(where, e)
        return skin_layout_from_config(cfg, source=where)

    # Read once while the file is unchanged (a layout is immutable: read-only arrays).
    return built_from_files(read, (path,), key=where)


def _explain_load_error(where: str, error: Exception):
    """Re-raise a failed typed load as a ConfigError naming the segment and field."""
    try:
        raw = yaml_load_file(where)
    except Exception as e:
        raise config_error_from(e, where=where) from None
    _check_raw(raw, where)
    for index, seg in enumerate(raw["segments"]):
        for key, value in seg.items():  # one field at a time, to name it
            try:
                yaml_load_typed(schema=SegmentConfig, data=yaml_dump({key: value}))
            except Exception as inner:
                raise ConfigError(f"wrong type ({inner}): {value!r}", where=where,
                                  item=_item(seg.get("id"), index), field=str(key)) from None
    raise ConfigError(f"cannot load: {first_line(error)}", where=where) from None


def skin_layout_from_config(cfg: SkinLayoutConfig, *, source: str = "<memory>") -> SkinLayout:
    """Arrays from a loaded config; validates and raises ConfigError on a bad segment."""
    if not cfg.segments:
        raise ConfigError("must be a non-empty list of segments", where=source, field="segments")
    arrays: dict[str, list] = {k: [] for k in _SHAPES}
    for index, seg in enumerate(cfg.segments):
        item = _item(seg.id, index)
        for f in fields(SegmentConfig):
            if getattr(seg, f.name) is None:
                raise ConfigError("missing required field", where=source, item=item,
                                  field=f.name)
        for name, shape in _SHAPES.items():
            value = getattr(seg, name)
            try:
                a = np.asarray(value, dtype=float)
            except (ValueError, TypeError):
                a = None
            if a is None or a.shape != shape:
                raise ConfigError(f"expected shape {list(shape)}, got {value!r}", where=source,
                                  item=item, field=name)
            arrays[name].append(a)
        for name in ("link", "geometry"):
            if not getattr(seg, name):
                raise ConfigError("must be a non-empty name", where=source, item=item,
                                  field=name)
    layout = SkinLayout(
        ids=np.array([s.id for s in cfg.segments], dtype=np.int64),
        can_ids=np.array([s.can_id for s in cfg.segments], dtype=np.int64),
        links=tuple(s.link for s in cfg.segments),
        geometry_names=tuple(s.geometry for s in cfg.segments),
        corners=np.array(arrays["corners"]),
        normals=np.array(arrays["normals"]),
        bulge=np.array(arrays["bulge"]),
        voltages=np.array(arrays["voltages"]),
        k_press=np.array([s.k_press for s in cfg.segments], dtype=float),
        tare=np.array([s.tare for s in cfg.segments], dtype=float),
        source=source,
    )
    for f in fields(layout):
        value = getattr(layout, f.name)
        if isinstance(value, np.ndarray):
            value.setflags(write=False)
    validate_skin_layout(layout)
    return layout


def skin_layout_to_config(layout: SkinLayout) -> SkinLayoutConfig:
    """The file schema of a layout (inverse of :func:`skin_layout_from_config`)."""
    return SkinLayoutConfig(segments=[
        SegmentConfig(
            id=int(layout.ids[i]), can_id=int(layout.can_ids[i]), link=layout.links[i],
            geometry=layout.geometry_names[i], corners=layout.corners[i].tolist(),
            normals=layout.normals[i].tolist(), bulge=layout.bulge[i].tolist(),
            voltages=layout.voltages[i].tolist(), k_press=float(layout.k_press[i]),
            tare=float(layout.tare[i]))
        for i in range(layout.num_segments)])


# --------------------------------------------------------------------------- validation


def _fail(layout: SkinLayout, index: int, field_name: str, message: str, *,
          error: type[ConfigError] = ConfigError):
    raise error(message, where=layout.source, item=f"segment {layout.ids[index]}",
                field=field_name)


def validate_skin_layout(layout: SkinLayout) -> None:
    """Self-consistency checks of a layout (no plant needed); raises ConfigError.

    Shapes, finiteness, unique positive ids, unique 11-bit CAN ids, degenerate
    patches, unit and outward (w.r.t. the corner orientation) normals, strictly
    convex voltage quads, ``k_press > 0``.
    """
    from drake_skin.skin.segments import check_quads

    n = len(layout.ids)
    src = layout.source
    shapes = {"ids": (n,), "can_ids": (n,), "corners": (n, 4, 3), "normals": (n, 4, 3),
              "bulge": (n, 2), "voltages": (n, 4, 2), "k_press": (n,), "tare": (n,)}
    for name, shape in shapes.items():
        if np.shape(getattr(layout, name)) != shape:
            raise ConfigError(f"expected shape {shape}, got {np.shape(getattr(layout, name))}",
                              where=src, field=name)
    if len(layout.links) != n or len(layout.geometry_names) != n:
        raise ConfigError("links and geometry_names need one entry per segment", where=src)
    for name in ("corners", "normals", "bulge", "voltages", "k_press", "tare"):
        a = np.asarray(getattr(layout, name), dtype=float)
        bad = np.flatnonzero(~np.all(np.isfinite(a.reshape(n, -1)), axis=1))
        if len(bad):
            error = CalibrationError if name in ("voltages", "k_press", "tare") else ConfigError
            _fail(layout, bad[0], name, f"non-finite value in {a[bad[0]].tolist()}", error=error)
    bad = np.flatnonzero(layout.ids <= 0)
    if len(bad):
        _fail(layout, bad[0], "id", "must be a positive integer")
    for name, values in (("id", layout.ids), ("can_id", layout.can_ids)):
        _, first, counts = np.unique(values, return_index=True, return_counts=True)
        if np.any(counts > 1):
            dup = values[first[counts > 1][0]]
            where_dup = np.flatnonzero(values == dup)
            label = f"0x{dup:x}" if name == "can_id" else str(dup)
            _fail(layout, where_dup[1], name,
                  f"duplicate {name} {label} (segments #{where_dup[0] + 1} and "
                  f"#{where_dup[1] + 1} in layout order)")
    bad = np.flatnonzero((layout.can_ids < 0) | (layout.can_ids > MAX_CAN_ID))
    if len(bad):
        _fail(layout, bad[0], "can_id",
              f"{layout.can_ids[bad[0]]} is not an 11-bit CAN id (0..0x{MAX_CAN_ID:x})")
    pairs = list(zip(layout.links, layout.geometry_names, strict=True))
    seen: dict[tuple[str, str], int] = {}
    for i, pair in enumerate(pairs):
        if pair in seen:
            _fail(layout, i, "geometry",
                  f"geometry {pair[1]!r} on {pair[0]!r} is also used by segment "
                  f"{layout.ids[seen[pair]]}")
        seen[pair] = i
    s = layout.corners
    patch_normal = np.cross(s[:, 2] - s[:, 0], s[:, 1] - s[:, 3])  # (N, 3)
    diag = np.maximum(np.linalg.norm(s[:, 2] - s[:, 0], axis=1),
                      np.linalg.norm(s[:, 1] - s[:, 3], axis=1))
    area = np.linalg.norm(patch_normal, axis=1)
    bad = np.flatnonzero(~(area > 1e-6 * np.maximum(diag, 1e-12) ** 2) | ~(diag > 1e-6))
    if len(bad):
        _fail(layout, bad[0], "corners", "degenerate patch (zero area or repeated corners)")
    norms = np.linalg.norm(layout.normals, axis=2)  # (N, 4)
    bad = np.argwhere(np.abs(norms - 1.0) > NORMAL_TOLERANCE)
    if len(bad):
        i, k = bad[0]
        _fail(layout, i, "normals", f"n{k + 1} is not unit length (|n{k + 1}| = "
              f"{norms[i, k]:.6g}, tolerance {NORMAL_TOLERANCE:g})")
    cosines = np.einsum("nkj,nj->nk", layout.normals, patch_normal / area[:, None])
    bad = np.argwhere(cosines <= 0.0)
    if len(bad):
        i, k = bad[0]
        _fail(layout, i, "normals",
              f"n{k + 1} = {(np.round(layout.normals[i, k], 6) + 0.0).tolist()} points inward: it "
              f"opposes the patch orientation (s3-s1)x(s2-s4) of the corners "
              f"(cos = {cosines[i, k]:.3f}); corners must run so that dS/dlambda x "
              f"dS/dalpha points outward")
    check_quads(layout.voltages, where=src, ids=layout.ids, field="voltages")
    bad = np.flatnonzero(~(layout.k_press > 0.0))
    if len(bad):
        _fail(layout, bad[0], "k_press", f"must be > 0 N/V, got {layout.k_press[bad[0]]:g}",
              error=CalibrationError)


# --------------------------------------------------------------------------- writing


def _num(x: float) -> str:
    """A float in YAML: a short decimal with a dot (never an exponent) and no -0."""
    x = float(x)
    if not math.isfinite(x):
        return ".nan" if math.isnan(x) else (".inf" if x > 0 else "-.inf")
    return np.format_float_positional(round(x, 9) + 0.0, trim="0")


def _vec(values) -> str:
    return "[" + ", ".join(_num(v) for v in values) + "]"


def _mat(rows) -> str:
    return "[" + ", ".join(_vec(r) for r in rows) + "]"


def skin_layout_to_yaml(layout: SkinLayout, *, header: str | None = None) -> str:
    """The layout as YAML text in the file schema (stable formatting, 1e-9 rounding)."""
    lines = [f"# {line}".rstrip() for line in (header or "").splitlines()]
    lines.append("segments:")
    for i in range(layout.num_segments):
        lines += [
            f"  - id: {int(layout.ids[i])}",
            f"    can_id: 0x{int(layout.can_ids[i]):03x}",
            f"    link: {layout.links[i]}",
            f"    geometry: {layout.geometry_names[i]}",
            f"    corners: {_mat(layout.corners[i])}",
            f"    normals: {_mat(layout.normals[i])}",
            f"    bulge: {_vec(layout.bulge[i])}",
            f"    voltages: {_mat(layout.voltages[i])}",
            f"    k_press: {_num(layout.k_press[i])}",
            f"    tare: {_num(layout.tare[i])}",
        ]
    return "\n".join(lines) + "\n"


def save_skin_layout(layout: SkinLayout, path: str | Path, *, header: str | None = None) -> None:
    """Validate ``layout`` and write it to ``path`` in the file schema."""
    validate_skin_layout(layout)
    Path(path).write_text(skin_layout_to_yaml(layout, header=header))


# --------------------------------------------------------------------------- against the plant


def validate_against_plant(layout: SkinLayout, plant, scene_graph, *,
                           instance_name: str = ROBOT_INSTANCE,
                           tolerance: float = CORNER_TOLERANCE) -> None:
    """Check a layout against a finalized plant and its SceneGraph (or its inspector).

    For every segment: its link is a body of model instance ``instance_name``;
    its geometry is a collision geometry of that body with that name; each corner
    lies within ``tolerance`` of that geometry's surface, and so does the patch
    surface (with its bulge) at a few interior points; and each normal points
    out of it (moving 2 mm along the normal from the corner increases the signed
    distance by more than 1 mm, i.e. the normal and the outward distance
    gradient agree to better than 60 degrees).  Works for Box, Convex / Mesh
    (its convex hull), Cylinder and Sphere geometries.  Raises ConfigError.
    """
    from drake_skin.skin.segments import contact_points

    inspector = (scene_graph.model_inspector() if hasattr(scene_graph, "model_inspector")
                 else scene_graph)
    if not plant.is_finalized():
        raise ValueError("validate_against_plant needs a finalized plant")
    if not plant.HasModelInstanceNamed(instance_name):
        raise ConfigError(f"the plant has no model instance {instance_name!r}",
                          where=layout.source)
    instance = plant.GetModelInstanceByName(instance_name)
    step = 2e-3
    for i in range(layout.num_segments):
        link = layout.links[i]
        if not plant.HasBodyNamed(link, instance):
            _fail(layout, i, "link", f"no body {link!r} in model instance {instance_name!r}")
        body = plant.GetBodyByName(link, instance)
        by_name = _geometries_by_name(plant, inspector, body, instance_name)
        name = layout.geometry_names[i]
        gid = by_name.get(name)
        if gid is None:
            _fail(layout, i, "geometry", f"no collision geometry {name!r} on body {link!r} "
                  f"(has: {', '.join(sorted(by_name))})")
        X_BG = inspector.GetPoseInFrame(gid)
        X_GB = X_BG.inverse()
        try:
            sdf = _signed_distance_function(inspector, gid)
        except ValueError as e:
            _fail(layout, i, "geometry", str(e))
        p_G = (X_GB.rotation().matrix() @ layout.corners[i].T).T + X_GB.translation()
        n_G = (X_GB.rotation().matrix() @ layout.normals[i].T).T
        d = sdf(p_G)
        bad = np.flatnonzero(np.abs(d) > tolerance)
        if len(bad):
            k = bad[0]
            _fail(layout, i, "corners",
                  f"s{k + 1} = {np.round(layout.corners[i, k], 6).tolist()} is "
                  f"{abs(d[k]) * 1e3:.2f} mm {'outside' if d[k] > 0 else 'inside'} the surface "
                  f"of geometry {name!r} (tolerance {tolerance * 1e3:g} mm)")
        unit = n_G / np.linalg.norm(n_G, axis=1, keepdims=True)
        rise = sdf(p_G + step * unit) - d
        bad = np.flatnonzero(rise <= 0.5 * step)
        if len(bad):
            k = bad[0]
            _fail(layout, i, "normals",
                  f"n{k + 1} = {(np.round(layout.normals[i, k], 6) + 0.0).tolist()} points inward "
                  f"(into geometry {name!r}: the signed distance changes by "
                  f"{rise[k] * 1e3:.2f} mm over {step * 1e3:g} mm along it)")
        S_B, _ = contact_points(layout.corners[i], layout.normals[i], _SAMPLES[:, 0],
                                _SAMPLES[:, 1], layout.bulge[i])
        d_S = sdf((X_GB.rotation().matrix() @ S_B.T).T + X_GB.translation())
        bad = np.flatnonzero(np.abs(d_S) > tolerance)
        if len(bad):
            k = bad[0]
            _fail(layout, i, "bulge",
                  f"the patch surface at (lambda, alpha) = {tuple(_SAMPLES[k].tolist())} is "
                  f"{abs(d_S[k]) * 1e3:.2f} mm {'outside' if d_S[k] > 0 else 'inside'} the "
                  f"surface of geometry {name!r} (tolerance {tolerance * 1e3:g} mm; "
                  f"bulge = {layout.bulge[i].tolist()})")


def _geometries_by_name(plant, inspector, body, instance_name: str) -> dict:
    """Collision geometries of a body by name, without the ``<instance>::`` scope."""
    prefix = f"{instance_name}::"
    out = {}
    for gid in plant.GetCollisionGeometriesForBody(body):
        name = inspector.GetName(gid)
        out[name.removeprefix(prefix)] = gid
    return out


def segment_geometry_ids(layout: SkinLayout, plant, scene_graph, *,
                         instance_name: str = ROBOT_INSTANCE) -> list:
    """The collision GeometryId of every segment, in layout order.

    Use it to map contact results to segments (``{gid: index}``).  ``scene_graph``
    may be the SceneGraph or its inspector; the plant must be finalized.  Raises
    ConfigError for an unknown link or geometry (see :func:`validate_against_plant`).
    """
    inspector = (scene_graph.model_inspector() if hasattr(scene_graph, "model_inspector")
                 else scene_graph)
    instance = plant.GetModelInstanceByName(instance_name)
    ids = []
    for i in range(layout.num_segments):
        if not plant.HasBodyNamed(layout.links[i], instance):
            _fail(layout, i, "link",
                  f"no body {layout.links[i]!r} in model instance {instance_name!r}")
        body = plant.GetBodyByName(layout.links[i], instance)
        gid = _geometries_by_name(plant, inspector, body, instance_name).get(
            layout.geometry_names[i])
        if gid is None:
            _fail(layout, i, "geometry", f"no collision geometry {layout.geometry_names[i]!r} "
                  f"on body {layout.links[i]!r}")
        ids.append(gid)
    return ids


def _signed_distance_function(inspector, gid):
    """Signed distance [m] (> 0 outside) to geometry ``gid``, points in its own frame G."""
    from pydrake.geometry import Box, Convex, Cylinder, Mesh, Sphere

    shape = inspector.GetShape(gid)
    if isinstance(shape, Box):
        half = np.array([shape.width(), shape.depth(), shape.height()]) / 2
        return lambda p: _box_distance(p, half)
    if isinstance(shape, Sphere):
        return lambda p: np.linalg.norm(p, axis=1) - shape.radius()
    if isinstance(shape, Cylinder):
        r, h = shape.radius(), shape.length() / 2

        def cylinder(p):
            d = np.stack([np.linalg.norm(p[:, :2], axis=1) - r, np.abs(p[:, 2]) - h], axis=1)
            return np.minimum(d.max(axis=1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=1)

        return cylinder
    if isinstance(shape, Convex | Mesh):
        hull = inspector.GetConvexHull(gid)
        triangles = _hull_triangles(hull)
        return lambda p: _polytope_distance(p, triangles)
    raise ValueError(f"cannot check corners on a {type(shape).__name__} geometry "
                     "(supported: Box, Convex, Mesh, Cylinder, Sphere)")


def _box_distance(p: np.ndarray, half: np.ndarray) -> np.ndarray:
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0.0), axis=1) + np.minimum(q.max(axis=1), 0.0)


def _hull_triangles(hull) -> np.ndarray:
    """(T, 3, 3) triangles (fans of the hull's polygons), outward counter-clockwise."""
    vertices = np.array([hull.vertex(i) for i in range(hull.num_vertices())])
    tris = []
    for f in range(hull.num_elements()):
        poly = hull.element(f)
        idx = [poly.vertex(j) for j in range(poly.num_vertices())]
        tris += [(idx[0], idx[j], idx[j + 1]) for j in range(1, len(idx) - 1)]
    return vertices[np.array(tris)]


def _polytope_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Exact signed distance from points ``p (P, 3)`` to a convex polytope's boundary."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]  # (T, 3)
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    rel = p[:, None, :] - a[None]  # (P, T, 3)
    plane = np.einsum("ptj,tj->pt", rel, normal)  # signed plane distances
    inside = np.all(plane <= 0.0, axis=1)
    # Unsigned distance to each triangle: to the plane if the projection falls inside
    # the triangle, else to the nearest edge.
    proj = p[:, None, :] - plane[..., None] * normal[None]
    edges = ((a, b), (b, c), (c, a))
    in_tri = np.ones(plane.shape, bool)
    edge_dist = np.full(plane.shape, np.inf)
    for u, v in edges:
        side = np.einsum("ptj,tj->pt", np.cross(v - u, proj - u[None]), normal)
        in_tri &= side >= 0.0
        e = v - u
        t = np.clip(np.einsum("ptj,tj->pt", p[:, None] - u[None], e) / np.sum(e * e, 1), 0, 1)
        closest = u[None] + t[..., None] * e[None]
        edge_dist = np.minimum(edge_dist, np.linalg.norm(p[:, None] - closest, axis=2))
    dist = np.where(in_tri, np.abs(plane), edge_dist).min(axis=1)
    return np.where(inside, -dist, dist)
