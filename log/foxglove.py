"""Builders of the Foxglove well-known messages (``log.schemas``' ``foxglove.*``) from
SI tuples: times in integer ns of simulated time, metres, radians; quaternions come in as
``(w, x, y, z)`` (the convention of ``scene.truth``) and leave as ``{x, y, z, w}``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from log.schemas import NS_PER_S, LogLevel, QuatWxyz, Rgba, Vec3


def timestamp(t_ns: int) -> dict[str, int]:
    """Simulated time (ns, ≥ 0) as a Foxglove ``{sec, nsec}``."""
    sec, nsec = divmod(t_ns, NS_PER_S)
    return {"sec": sec, "nsec": nsec}


def vector3(v: Vec3) -> dict[str, float]:
    """``(x, y, z)`` → ``{x, y, z}``."""
    return {"x": v[0], "y": v[1], "z": v[2]}


def quaternion(q: QuatWxyz) -> dict[str, float]:
    """``(w, x, y, z)`` → Foxglove's ``{x, y, z, w}``."""
    return {"x": q[1], "y": q[2], "z": q[3], "w": q[0]}


def pose(position: Vec3, q: QuatWxyz) -> dict[str, dict[str, float]]:
    """A ``foxglove.Pose``: position (m) and orientation quaternion ``(w, x, y, z)``."""
    return {"position": vector3(position), "orientation": quaternion(q)}


def pose_in_frame(t_ns: int, frame_id: str, position: Vec3, q: QuatWxyz) -> dict[str, Any]:
    """A ``foxglove.PoseInFrame`` message."""
    return {"timestamp": timestamp(t_ns), "frame_id": frame_id, "pose": pose(position, q)}


def frame_transform(t_ns: int, parent: str, child: str, translation: Vec3,
                    q: QuatWxyz) -> dict[str, Any]:
    """A ``foxglove.FrameTransform``: the child's origin (m) and rotation ``(w, x, y, z)``
    in the parent frame."""
    return {"timestamp": timestamp(t_ns), "parent_frame_id": parent, "child_frame_id": child,
            "translation": vector3(translation), "rotation": quaternion(q)}


def log_line(t_ns: int, level: LogLevel, message: str, name: str, file: str = "",
             line: int = 0) -> dict[str, Any]:
    """A ``foxglove.Log`` message (``/events``)."""
    return {"timestamp": timestamp(t_ns), "level": int(level), "message": message,
            "name": name, "file": file, "line": line}


def raw_image_mono8(t_ns: int, frame_id: str, pixels: NDArray[np.uint8]) -> dict[str, Any]:
    """A ``foxglove.RawImage`` from a grey image of shape (height, width); the pixel bytes
    are base64-encoded by the log writer."""
    if pixels.dtype != np.uint8 or pixels.ndim != 2:
        raise ValueError(f"mono8 needs a 2-D uint8 image, got {pixels.dtype} {pixels.shape}")
    height, width = pixels.shape
    return {"timestamp": timestamp(t_ns), "frame_id": frame_id, "width": width,
            "height": height, "encoding": "mono8", "step": width, "data": pixels.tobytes()}


def color(rgba: Rgba) -> dict[str, float]:
    """``(r, g, b, a)``, each 0 to 1 → ``foxglove.Color``."""
    return {"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]}


def cube(position: Vec3, q: QuatWxyz, size: Vec3, rgba: Rgba) -> dict[str, Any]:
    """A ``foxglove.CubePrimitive``: centre (m), orientation, edge lengths (m), colour."""
    return {"pose": pose(position, q), "size": vector3(size), "color": color(rgba)}


def sphere(position: Vec3, q: QuatWxyz, size: Vec3, rgba: Rgba) -> dict[str, Any]:
    """A ``foxglove.SpherePrimitive``: centre (m), orientation, diameters (m), colour."""
    return {"pose": pose(position, q), "size": vector3(size), "color": color(rgba)}


def cylinder(position: Vec3, q: QuatWxyz, size: Vec3, rgba: Rgba, bottom_scale: float = 1.0,
             top_scale: float = 1.0) -> dict[str, Any]:
    """A ``foxglove.CylinderPrimitive`` along its z axis: centre (m), orientation, bounding
    box (m), colour; the scales shrink the faces (1, 1 is a cylinder)."""
    return {"pose": pose(position, q), "size": vector3(size), "bottom_scale": bottom_scale,
            "top_scale": top_scale, "color": color(rgba)}


def scene_entity(t_ns: int, frame_id: str, entity_id: str, *,
                 cubes: Sequence[dict[str, Any]] = (),
                 spheres: Sequence[dict[str, Any]] = (),
                 cylinders: Sequence[dict[str, Any]] = (),
                 frame_locked: bool = False,
                 metadata: Mapping[str, str] | None = None) -> dict[str, Any]:
    """A ``foxglove.SceneEntity`` that lives until replaced, with every field Foxglove
    requires (the unused primitive lists empty)."""
    return {"timestamp": timestamp(t_ns), "frame_id": frame_id, "id": entity_id,
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": frame_locked,
            "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
            "arrows": [], "cubes": list(cubes), "spheres": list(spheres),
            "cylinders": list(cylinders), "lines": [], "triangles": [], "texts": [],
            "models": []}


def scene_update(entities: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A ``foxglove.SceneUpdate`` that adds or replaces ``entities`` and deletes nothing."""
    return {"deletions": [], "entities": list(entities)}
