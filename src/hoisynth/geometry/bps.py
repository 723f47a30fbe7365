"""Basis point set (BPS) encoding of object shape (Prokudin, Lassner and Romero, ICCV 2019).

A fixed set of K basis points is drawn once, uniformly in a ball; an object is described by the
distance from every basis point to the object's nearest surface point (and optionally the offset
vector to it). The feature has the same length for every object and the same order, so a network
can consume it directly; DiffH2O and FlowHOI condition their generators on the BPS of the object
mesh.

Conventions:

- Objects are encoded in their canonical frame, centred at the origin (e.g.
  ``mesh.centered()``), so the basis covers them. The default radius 0.15 m fits hand-held
  objects: GRAB objects fit in a ball of roughly 0.15-0.2 m radius around their centre, and
  surface parts outside the ball are still felt because every feature is the distance to the
  *nearest* surface point, wherever it is.
- For meshes the nearest point is on the continuous surface (triangles), not just a vertex, so
  the encoding does not depend on the tessellation.
- The basis is part of a trained model: save it with :meth:`BPSBasis.save` next to the weights.

Units: metres. Features are float32.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import safetensors.numpy

from hoisynth._io import atomic_save_npz, atomic_write_bytes
from hoisynth.errors import BasisFileError
from hoisynth.geometry.mesh import ObjectMesh

#: Default basis-ball radius in metres (see the module docstring).
DEFAULT_RADIUS = 0.15

EncodeMode = Literal["distance", "delta", "both"]


def sample_ball(num_points: int, radius: float, rng: np.random.Generator) -> np.ndarray:
    """(num_points, 3) float64 points uniform in the ball of ``radius`` around the origin.

    A normalised Gaussian gives a uniform direction; ``radius * U**(1/3)`` gives a radius whose
    density grows like r^2, i.e. uniform volume density.
    """
    d = rng.standard_normal((num_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = radius * np.cbrt(rng.random(num_points))
    return d * r[:, None]


@dataclass(frozen=True, eq=False)
class BPSBasis:
    """A fixed basis point set.

    Attributes:
        points: (K, 3) float64 basis positions in metres, inside the ball of ``radius``.
        radius: ball radius in metres.
        seed: seed the basis was drawn with (-1 if unknown).
    """

    points: np.ndarray
    radius: float
    seed: int = -1

    def __post_init__(self) -> None:
        pts = np.ascontiguousarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise ValueError(f"basis points must have shape (K, 3), got {pts.shape}")
        pts.flags.writeable = False
        object.__setattr__(self, "points", pts)

    @classmethod
    def create(
        cls, num_points: int = 1024, radius: float = DEFAULT_RADIUS, seed: int = 0
    ) -> BPSBasis:
        """Draw ``num_points`` basis points uniformly in a ball of ``radius`` metres.

        The same ``(num_points, radius, seed)`` always gives the same basis.
        """
        if int(num_points) != num_points or num_points < 1:
            raise ValueError(f"num_points must be a positive integer, got {num_points!r}")
        if not (np.isfinite(radius) and radius > 0):
            raise ValueError(f"radius must be a positive number of metres, got {radius!r}")
        rng = np.random.default_rng(seed)
        return cls(sample_ball(int(num_points), float(radius), rng), float(radius), int(seed))

    @property
    def num_points(self) -> int:
        """Number of basis points K."""
        return len(self.points)

    # ------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        """Write the basis atomically as ``.npz`` or ``.safetensors`` (chosen by the suffix)."""
        p = Path(path)
        arrays = {
            "points": self.points,
            "radius": np.array([self.radius], dtype=np.float64),
            "seed": np.array([self.seed], dtype=np.int64),
        }
        if p.suffix == ".npz":
            atomic_save_npz(p, **arrays)
        elif p.suffix == ".safetensors":
            meta = {"format": "hoisynth-bps", "info": json.dumps({"num_points": self.num_points})}
            atomic_write_bytes(p, safetensors.numpy.save(arrays, metadata=meta))
        else:
            raise BasisFileError(
                f"cannot save BPS basis to '{p.name}': use a .npz or .safetensors file name"
            )

    @classmethod
    def load(cls, path: str | Path) -> BPSBasis:
        """Read a basis written by :meth:`save` (no pickles are loaded)."""
        p = Path(path)
        if not p.is_file():
            raise BasisFileError(
                f"BPS basis file '{p}' does not exist; pass the basis saved with the model"
            )
        try:
            if p.suffix == ".npz":
                with np.load(p, allow_pickle=False) as data:
                    arrays = {k: np.asarray(data[k]) for k in data.files}
            elif p.suffix == ".safetensors":
                arrays = safetensors.numpy.load_file(p)
            else:
                raise BasisFileError(
                    f"BPS basis file '{p.name}' has an unknown suffix; use .npz or .safetensors"
                )
        except BasisFileError:
            raise
        except Exception as exc:
            raise BasisFileError(
                f"could not read BPS basis '{p.name}' ({type(exc).__name__}); "
                "the file is damaged: re-save it with BPSBasis.save"
            ) from None
        missing = {"points", "radius"} - set(arrays)
        pts = arrays.get("points")
        if missing or pts is None or pts.ndim != 2 or pts.shape[1:] != (3,) or len(pts) == 0:
            raise BasisFileError(
                f"BPS basis '{p.name}' lacks a (K, 3) 'points' array and 'radius'; "
                "re-save it with BPSBasis.save"
            )
        if not np.isfinite(pts).all():
            raise BasisFileError(f"BPS basis '{p.name}' has non-finite points; re-create it")
        seed = int(arrays["seed"].reshape(-1)[0]) if "seed" in arrays else -1
        return cls(pts, float(arrays["radius"].reshape(-1)[0]), seed)

    # ------------------------------------------------------------------ encoding
    def _encode_one(self, obj: Any) -> tuple[np.ndarray, np.ndarray]:
        """(K,) distances and (K, 3) offsets from the basis to one object's nearest points."""
        if isinstance(obj, ObjectMesh):
            nearest, dist, _ = obj.closest_points(self.points)
        else:
            from scipy.spatial import cKDTree  # here: scipy.spatial takes ~0.3 s to import

            cloud = _as_cloud(obj)
            dist, idx = cKDTree(cloud).query(self.points, k=1)
            nearest = cloud[idx]
        return np.asarray(dist), nearest - self.points

    def encode(
        self,
        objects: ObjectMesh | np.ndarray | Sequence[Any],
        mode: EncodeMode = "distance",
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """BPS features of one object or a batch.

        Args:
            objects: an :class:`ObjectMesh`, a (P, 3) point cloud (numpy or torch), a (B, P, 3)
                array of point clouds, or a list/tuple mixing meshes and point clouds.
            mode: ``"distance"``: (K,) distance to the nearest surface point; ``"delta"``:
                (K, 3) offset ``nearest - basis_point``; ``"both"``: the tuple of the two.

        Returns:
            float32 features: (K,) / (K, 3) for one object, (B, K) / (B, K, 3) for a batch.
        """
        if mode not in ("distance", "delta", "both"):
            raise ValueError(f"mode must be 'distance', 'delta' or 'both', got {mode!r}")
        single = isinstance(objects, ObjectMesh) or (
            not isinstance(objects, (list, tuple)) and np.ndim(_to_numpy(objects)) == 2
        )
        items = [objects] if single else list(_iter_batch(objects))
        if not items:
            raise ValueError("no objects to encode")
        encoded = [self._encode_one(o) for o in items]
        dist = np.stack([e[0] for e in encoded]).astype(np.float32)
        delta = np.stack([e[1] for e in encoded]).astype(np.float32)
        if single:
            dist, delta = dist[0], delta[0]
        if mode == "distance":
            return dist
        if mode == "delta":
            return delta
        return dist, delta


def _to_numpy(x: Any) -> Any:
    if hasattr(x, "detach"):  # torch tensor
        return x.detach().cpu().numpy()
    return x


def _iter_batch(objects: Any) -> Sequence[Any]:
    if isinstance(objects, (list, tuple)):
        return objects
    arr = np.asarray(_to_numpy(objects))
    if arr.ndim != 3:
        raise ValueError(
            f"expected an ObjectMesh, a (P, 3) / (B, P, 3) point array or a list, got {arr.shape}"
        )
    return list(arr)


def _as_cloud(obj: Any) -> np.ndarray:
    cloud = np.asarray(_to_numpy(obj), dtype=np.float64)
    if cloud.ndim != 2 or cloud.shape[1] != 3 or len(cloud) == 0:
        raise ValueError(f"a point cloud must have shape (P, 3) with P >= 1, got {cloud.shape}")
    if not np.isfinite(cloud).all():
        raise ValueError("point cloud contains NaN or infinite values")
    return cloud
