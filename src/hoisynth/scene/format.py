"""The scene format: labelled boxes with an exact signed distance, and named goal regions.

A :class:`Scene` is what stands around the object on the table: the table itself, a back wall,
shelves and boxes/obstacles. Every part is a (possibly yawed) box, so its signed distance is
closed form and exact (Quilez's box SDF); the scene's SDF is the minimum over its parts, exact
outside the parts and wherever they do not overlap (the sampler makes parts that only touch).
World frame as everywhere in hoisynth: metres, z-up, the table top at z = 0, the person at
negative y facing +y; signed distances are negative inside.

A :class:`GoalRegion` names a place the object can be put ("top shelf", "left of the red box"):
an axis-aligned box that the object's base centre (its frame origin, which sits on the surface
it rests on) must end inside, the phrase texts use for it and the part it rests on.

Files (:meth:`Scene.save` / :func:`load_scene`, written atomically):

- ``.json``: ``{"format": "hoisynth.scene", "version": 1, "name": ..., "parts": [{"name",
  "label", "center", "half_size", "yaw"}], "goals": [{"name", "phrase", "center", "half_size",
  "support"}]}``;
- ``.npz``: the same as arrays (``part_center`` (P, 3), ``part_half_size`` (P, 3),
  ``part_yaw`` (P,), ``part_label``/``part_name`` (P,) str, ``goal_*`` likewise, ``format``,
  ``version``, ``name``), so a scene can ride along a point cloud in one file.

A sequence made with a scene keeps it in ``metadata["scene"]`` (:meth:`Scene.to_dict`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from hoisynth._io import atomic_save_npz, atomic_write_text, read_json
from hoisynth.errors import HoisynthError

#: World points (..., 3) as a numpy array or a torch tensor; the result is of the same kind.
Points = TypeVar("Points", np.ndarray, torch.Tensor)

FORMAT = "hoisynth.scene"
VERSION = 1
#: Part classes the sampler uses (any label text is allowed in a file).
PART_CLASSES = ("table", "wall", "shelf", "box")


class SceneError(HoisynthError):
    """A scene file or scene input is unreadable, malformed or does not fit."""


def _vec3(value: Any, what: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        raise SceneError(f"{what} must be 3 finite numbers, got {value!r}; fix the scene file")
    return arr


@dataclass
class SceneBox:
    """One part of a scene: a box ``center`` +- ``half_size`` turned by ``yaw`` about z.

    Attributes:
        label: what it is, in words ("table", "wall", "shelf", "box", "red box", ...); the text
            the semantic point features are made from.
        center: (3,) metres.
        half_size: (3,) metres, all > 0.
        yaw: rotation about the vertical axis through ``center`` (rad).
        name: unique id in the scene ("table", "shelf_top", "box_0"); defaults to the label.
    """

    label: str
    center: np.ndarray
    half_size: np.ndarray
    yaw: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        self.center = _vec3(self.center, f"part {self.label!r} center")
        self.half_size = _vec3(self.half_size, f"part {self.label!r} half_size")
        if np.any(self.half_size <= 0):
            raise SceneError(
                f"part {self.label!r} has half_size {self.half_size.tolist()}; "
                "every half size must be > 0"
            )
        if not isinstance(self.label, str) or not self.label.strip():
            raise SceneError("a scene part has an empty label; give every part a label text")
        self.yaw = float(self.yaw)
        self.name = self.name or self.label

    @property
    def top(self) -> float:
        """Height of the top face (z of the highest point)."""
        return float(self.center[2] + self.half_size[2])

    def to_local(self, points: Points) -> Points:
        """World points (..., 3) in the box frame (origin at the centre, axes along the sides)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        if torch.is_tensor(points):
            d = points - torch.as_tensor(self.center, dtype=points.dtype, device=points.device)
            x = c * d[..., 0] + s * d[..., 1]
            y = -s * d[..., 0] + c * d[..., 1]
            return torch.stack([x, y, d[..., 2]], dim=-1)
        d = np.asarray(points, dtype=np.float64) - self.center
        return np.stack(
            [c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], -1
        )

    def sdf(self, points: Points) -> Points:
        """Exact signed distance (...,) of points (..., 3): |max(q, 0)| + min(max_i q_i, 0)
        with q = |p_local| - half_size (numpy in, numpy out; torch in, torch out)."""
        p = self.to_local(points)
        if torch.is_tensor(p):
            q = p.abs() - torch.as_tensor(self.half_size, dtype=p.dtype, device=p.device)
            return q.clamp(min=0).norm(dim=-1) + q.max(dim=-1).values.clamp(max=0)
        q = np.abs(p) - self.half_size
        return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(axis=-1), 0.0)

    def corners(self) -> np.ndarray:
        """(8, 3) world corners."""
        signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
        local = signs * self.half_size
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return local @ rot.T + self.center

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "label": self.label,
            "center": [round(float(v), 6) for v in self.center],
            "half_size": [round(float(v), 6) for v in self.half_size],
            "yaw": round(self.yaw, 6),
        }


def _union_sdf_numpy(parts: list[SceneBox], p: np.ndarray, chunk: int = 65536) -> np.ndarray:
    """min over parts of the box SDF, all parts at once (chunks of points bound the memory)."""
    centre = np.stack([b.center for b in parts])  # (P, 3)
    half = np.stack([b.half_size for b in parts])
    cos = np.cos([b.yaw for b in parts])[:, None]
    sin = np.sin([b.yaw for b in parts])[:, None]
    flat = p.reshape(-1, 3)
    out = np.empty(len(flat))
    for i in range(0, len(flat), chunk):
        d = flat[None, i : i + chunk] - centre[:, None]  # (P, M, 3)
        q = np.stack(
            [
                np.abs(cos * d[..., 0] + sin * d[..., 1]),
                np.abs(-sin * d[..., 0] + cos * d[..., 1]),
                np.abs(d[..., 2]),
            ],
            -1,
        )
        q -= half[:, None]
        sd = np.sqrt((np.maximum(q, 0.0) ** 2).sum(-1)) + np.minimum(q.max(-1), 0.0)
        out[i : i + chunk] = sd.min(0)
    return out.reshape(p.shape[:-1])


@dataclass
class GoalRegion:
    """A named place for the object: its base centre must end inside ``center`` +- ``half_size``.

    Attributes:
        name: id ("top_shelf", "left_of_box_0").
        phrase: how texts say it ("on the top shelf", "to the left of the red box").
        center, half_size: axis-aligned region (metres) for the object's base centre.
        support: name of the part the object rests on there ("shelf_top", "table").
    """

    name: str
    phrase: str
    center: np.ndarray
    half_size: np.ndarray
    support: str = "table"

    def __post_init__(self) -> None:
        self.center = _vec3(self.center, f"goal {self.name!r} center")
        self.half_size = _vec3(self.half_size, f"goal {self.name!r} half_size")
        if np.any(self.half_size < 0):
            raise SceneError(f"goal {self.name!r} has a negative half_size; use sizes >= 0")

    def contains(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """(...,) bool: points (..., 3) inside the region."""
        d = np.abs(np.asarray(points, float) - self.center) - self.half_size
        return np.all(d <= tol, axis=-1)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(...,) Euclidean distance of points (..., 3) to the region (0 inside)."""
        d = np.abs(np.asarray(points, float) - self.center) - self.half_size
        return np.linalg.norm(np.maximum(d, 0.0), axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "phrase": self.phrase,
            "center": [round(float(v), 6) for v in self.center],
            "half_size": [round(float(v), 6) for v in self.half_size],
            "support": self.support,
        }


@dataclass
class Scene:
    """A table-top scene: labelled box parts with an exact SDF and named goal regions."""

    parts: list[SceneBox] = field(default_factory=list)
    goals: list[GoalRegion] = field(default_factory=list)
    name: str = ""

    def __post_init__(self) -> None:
        if not self.parts:
            raise SceneError("a scene needs at least one part (e.g. the table)")
        names = [p.name for p in self.parts]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SceneError(f"scene part names {dup} are used twice; give every part its own name")
        known = set(names)
        for goal in self.goals:
            if goal.support not in known:
                raise SceneError(
                    f"goal {goal.name!r} rests on {goal.support!r}, which is not a part of the "
                    f"scene ({sorted(known)}); name an existing part as its support"
                )

    def translated(self, offset: Any) -> Scene:
        """The same scene moved by ``offset`` (3,) metres (parts and goals)."""
        off = _vec3(offset, "offset")
        return Scene(
            [replace(p, center=p.center + off) for p in self.parts],
            [replace(g, center=g.center + off) for g in self.goals],
            self.name,
        )

    # ------------------------------------------------------------------ geometry
    def sdf(self, points: Points, exclude: tuple[str, ...] = ()) -> Points:
        """Signed distance (...,) of points (..., 3) to the union of the parts (minus ``exclude``)."""
        parts = [p for p in self.parts if p.name not in exclude]
        if not parts:
            raise SceneError(f"excluding {list(exclude)} leaves no scene part")
        if not torch.is_tensor(points):
            return _union_sdf_numpy(parts, np.asarray(points, dtype=np.float64))
        out = parts[0].sdf(points)
        for part in parts[1:]:
            d = part.sdf(points)
            out = torch.minimum(out, d) if torch.is_tensor(out) else np.minimum(out, d)
        return out

    def nearest_part(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (...,), index of the nearest part (...,)) for points (..., 3)."""
        d = np.stack([p.sdf(points) for p in self.parts], axis=-1)
        idx = d.argmin(axis=-1)
        return np.take_along_axis(d, idx[..., None], -1)[..., 0], idx

    def part(self, name: str) -> SceneBox:
        for p in self.parts:
            if p.name == name:
                return p
        raise SceneError(
            f"the scene has no part {name!r}; its parts: {[p.name for p in self.parts]}"
        )

    def goal(self, name: str) -> GoalRegion:
        for g in self.goals:
            if g.name == name:
                return g
        raise SceneError(
            f"the scene has no goal region {name!r}; its goals: {[g.name for g in self.goals]}"
        )

    @property
    def labels(self) -> list[str]:
        return [p.label for p in self.parts]

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo (3,), hi (3,)) of all parts."""
        corners = np.concatenate([p.corners() for p in self.parts])
        return corners.min(0), corners.max(0)

    # ------------------------------------------------------------------ serialisation
    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "version": VERSION,
            "name": self.name,
            "parts": [p.to_dict() for p in self.parts],
            "goals": [g.to_dict() for g in self.goals],
        }

    @classmethod
    def from_dict(cls, data: Any, source: str = "scene") -> Scene:
        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise SceneError(
                f'{source} is not a hoisynth scene (no "format": "{FORMAT}"); '
                "write it with Scene.save or see docs/scenes.md"
            )
        if int(data.get("version", 0)) > VERSION:
            raise SceneError(
                f"{source} is scene format version {data['version']}, newer than this hoisynth "
                f"({VERSION}); upgrade hoisynth"
            )
        try:
            parts = [
                SceneBox(
                    label=str(p["label"]),
                    center=p["center"],
                    half_size=p["half_size"],
                    yaw=float(p.get("yaw", 0.0)),
                    name=str(p.get("name", "")),
                )
                for p in data.get("parts", [])
            ]
            goals = [
                GoalRegion(
                    name=str(g["name"]),
                    phrase=str(g.get("phrase", g["name"])),
                    center=g["center"],
                    half_size=g["half_size"],
                    support=str(g.get("support", "table")),
                )
                for g in data.get("goals", [])
            ]
        except (KeyError, TypeError) as exc:
            raise SceneError(
                f"{source} has a part or goal without {exc}; every part needs label, center "
                "and half_size, every goal name, center and half_size"
            ) from exc
        return cls(parts=parts, goals=goals, name=str(data.get("name", "")))

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "format": np.array(FORMAT),
            "version": np.array(VERSION),
            "name": np.array(self.name),
            "part_name": np.array([p.name for p in self.parts]),
            "part_label": np.array([p.label for p in self.parts]),
            "part_center": np.stack([p.center for p in self.parts]),
            "part_half_size": np.stack([p.half_size for p in self.parts]),
            "part_yaw": np.array([p.yaw for p in self.parts]),
            "goal_name": np.array([g.name for g in self.goals], dtype=np.str_),
            "goal_phrase": np.array([g.phrase for g in self.goals], dtype=np.str_),
            "goal_support": np.array([g.support for g in self.goals], dtype=np.str_),
            "goal_center": np.array([g.center for g in self.goals]).reshape(-1, 3),
            "goal_half_size": np.array([g.half_size for g in self.goals]).reshape(-1, 3),
        }

    @classmethod
    def from_arrays(cls, arrays: Any, source: str = "scene") -> Scene:
        try:
            if str(arrays["format"]) != FORMAT:
                raise KeyError("format")
            data = {
                "format": FORMAT,
                "version": int(arrays["version"]),
                "name": str(arrays["name"]),
                "parts": [
                    {
                        "name": str(n),
                        "label": str(lab),
                        "center": c,
                        "half_size": h,
                        "yaw": float(y),
                    }
                    for n, lab, c, h, y in zip(
                        arrays["part_name"],
                        arrays["part_label"],
                        arrays["part_center"],
                        arrays["part_half_size"],
                        arrays["part_yaw"],
                        strict=True,
                    )
                ],
                "goals": [
                    {
                        "name": str(n),
                        "phrase": str(p),
                        "support": str(s),
                        "center": c,
                        "half_size": h,
                    }
                    for n, p, s, c, h in zip(
                        arrays["goal_name"],
                        arrays["goal_phrase"],
                        arrays["goal_support"],
                        arrays["goal_center"],
                        arrays["goal_half_size"],
                        strict=True,
                    )
                ],
            }
        except (KeyError, ValueError) as exc:
            raise SceneError(
                f"{source} has no hoisynth scene arrays (missing or bad {exc}); "
                "write it with Scene.save(path.npz) or see docs/scenes.md"
            ) from exc
        return cls.from_dict(data, source)

    def save(self, path: str | Path) -> Path:
        """Write ``path`` (.json or .npz) atomically; returns the path."""
        path = Path(path)
        if path.suffix == ".json":
            atomic_write_text(path, json.dumps(self.to_dict(), indent=1))
        elif path.suffix == ".npz":
            atomic_save_npz(path, **self.to_arrays())
        else:
            raise SceneError(f"cannot write a scene to {path.name}; use a .json or .npz file name")
        return path


def load_scene(path: str | Path) -> Scene:
    """Read a scene written by :meth:`Scene.save` (.json or .npz)."""
    path = Path(path)
    if not path.is_file():
        raise SceneError(
            f"scene file {path} does not exist; give the path of a .json or .npz scene"
        )
    if path.suffix == ".json":
        return Scene.from_dict(read_json(path, SceneError, "fix or rewrite it"), str(path))
    if path.suffix == ".npz":
        try:
            with np.load(path, allow_pickle=False) as arrays:
                return Scene.from_arrays({k: arrays[k] for k in arrays.files}, str(path))
        except (OSError, ValueError) as exc:
            raise SceneError(f"{path} is not a readable .npz ({exc}); rewrite it") from exc
    raise SceneError(f"{path.name}: scenes are .json or .npz files")
