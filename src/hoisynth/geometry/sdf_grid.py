"""Dense signed-distance grids with differentiable trilinear lookup in torch.

Exact mesh distances (:meth:`ObjectMesh.signed_distance`) are fast but not differentiable and run
on the CPU in numpy. Optimisation losses (penetration, contact) need distances of many hand
points with gradients, on any device: :class:`SDFGrid` samples the signed distance once on a
regular grid and interpolates it trilinearly in torch.

Sign convention: negative inside the object, positive outside (as everywhere in hoisynth).
Units: metres.
"""

from __future__ import annotations

import hashlib
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from hoisynth._io import atomic_save_npz
from hoisynth.geometry.mesh import ObjectMesh

#: Bump when the grid layout or the distance computation changes, to invalidate old caches.
CACHE_VERSION = 1


def grid_layout(
    bounds: np.ndarray, resolution: int, padding: float
) -> tuple[np.ndarray, float, tuple[int, int, int]]:
    """Regular grid with cubic voxels covering ``bounds`` grown by ``padding`` on every side.

    The longest padded axis gets ``resolution`` samples; the other axes get as many samples of
    the same spacing as needed to cover their extent, centred on the padded box (at least 2).

    Args:
        bounds: (2, 3) minimum and maximum corner in metres.
        resolution: samples along the longest axis (>= 2).
        padding: margin in metres added around the bounds (>= 0).

    Returns:
        origin: (3,) position of sample (0, 0, 0).
        spacing: voxel edge length in metres.
        shape: samples per axis (nx, ny, nz).
    """
    if int(resolution) != resolution or resolution < 2:
        raise ValueError(f"resolution must be an integer >= 2, got {resolution!r}")
    if not (np.isfinite(padding) and padding >= 0):
        raise ValueError(f"padding must be a non-negative number of metres, got {padding!r}")
    lo = np.asarray(bounds[0], dtype=np.float64) - padding
    hi = np.asarray(bounds[1], dtype=np.float64) + padding
    ext = hi - lo
    spacing = float(ext.max()) / (resolution - 1)
    counts = np.maximum(np.ceil(ext / spacing - 1e-9).astype(np.int64) + 1, 2)
    counts[int(np.argmax(ext))] = resolution
    centre = 0.5 * (lo + hi)
    origin = centre - 0.5 * (counts - 1) * spacing
    return origin, spacing, (int(counts[0]), int(counts[1]), int(counts[2]))


def grid_points(origin: np.ndarray, spacing: float, shape: tuple[int, int, int]) -> np.ndarray:
    """(nx, ny, nz, 3) float64 sample positions; index (i, j, k) is origin + spacing * (i, j, k)."""
    axes = [origin[a] + spacing * np.arange(shape[a]) for a in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)


def compute_sdf_values(
    mesh: ObjectMesh, origin: np.ndarray, spacing: float, shape: tuple[int, int, int]
) -> np.ndarray:
    """(nx, ny, nz) float64 exact signed distances of the grid samples to ``mesh``."""
    pts = grid_points(origin, spacing, shape).reshape(-1, 3)
    return mesh.signed_distance(pts).reshape(shape)


def _cache_key(mesh: ObjectMesh, resolution: int, padding: float) -> str:
    text = f"sdfgrid-v{CACHE_VERSION}|{mesh.fingerprint}|{int(resolution)}|{float(padding)!r}"
    return hashlib.sha256(text.encode()).hexdigest()


def _load_cached(path: Path, key: str) -> tuple[np.ndarray, np.ndarray, float] | None:
    """Arrays from a cache file, or None if it is missing, unreadable or for another mesh."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            if str(data["key"]) != key:
                return None
            values = np.asarray(data["values"], dtype=np.float64)
            origin = np.asarray(data["origin"], dtype=np.float64)
            spacing = float(data["spacing"])
    except (OSError, KeyError, ValueError):
        return None  # corrupt or foreign file: recompute and overwrite
    if values.ndim != 3 or origin.shape != (3,) or not np.isfinite(values).all():
        return None
    return values, origin, spacing


class SDFGrid(torch.nn.Module):
    """Signed distance sampled on a regular grid, queried by differentiable trilinear
    interpolation.

    Buffers (moved by ``.to(device)`` / ``.double()``): ``values`` (nx, ny, nz), ``origin`` (3,),
    ``spacing`` (scalar). Queries run in the dtype and on the device of the grid.

    Outside the grid the result is the value at the nearest grid point plus the distance to the
    grid box, so it keeps growing away from the object and has gradients pointing outward.
    """

    values: torch.Tensor
    origin: torch.Tensor
    spacing: torch.Tensor

    def __init__(self, values: Any, origin: Any, spacing: float, name: str = "object") -> None:
        """
        Args:
            values: (nx, ny, nz) signed distances in metres at origin + spacing * (i, j, k);
                every axis needs at least 2 samples.
            origin: (3,) position of sample (0, 0, 0) in metres.
            spacing: voxel edge length in metres (> 0).
            name: label of the object the grid was built from.
        """
        super().__init__()
        v = torch.as_tensor(values)
        if not v.is_floating_point():
            v = v.to(torch.get_default_dtype())
        if v.ndim != 3 or min(v.shape) < 2:
            raise ValueError(f"values must have shape (nx, ny, nz) with each >= 2, got {v.shape}")
        if not (np.isfinite(spacing) and spacing > 0):
            raise ValueError(f"spacing must be positive, got {spacing!r}")
        o = torch.as_tensor(origin, dtype=v.dtype, device=v.device)
        if o.shape != (3,):
            raise ValueError(f"origin must have shape (3,), got {tuple(o.shape)}")
        self.name = name
        self.register_buffer("values", v.contiguous())
        self.register_buffer("origin", o.clone())
        self.register_buffer(
            "spacing", torch.tensor(float(spacing), dtype=v.dtype, device=v.device)
        )

    @classmethod
    def from_mesh(
        cls,
        mesh: ObjectMesh,
        resolution: int = 64,
        padding: float = 0.02,
        cache_dir: str | Path | None = None,
        dtype: torch.dtype = torch.float32,
    ) -> SDFGrid:
        """Sample ``mesh``'s signed distance on a grid (see :func:`grid_layout`).

        Args:
            mesh: the object, in the frame the grid will be queried in.
            resolution: samples along the longest axis of the padded bounds.
            padding: margin in metres around the mesh bounds.
            cache_dir: if given, the grid is stored there as ``sdf_<hash>.npz`` keyed by the
                mesh arrays, resolution and padding; later calls with the same inputs load it.
            dtype: floating dtype of the returned grid (the cache stores float64).
        """
        origin, spacing, shape = grid_layout(mesh.bounds, resolution, padding)
        key = _cache_key(mesh, resolution, padding)
        path = Path(cache_dir) / f"sdf_{key[:32]}.npz" if cache_dir is not None else None
        cached = _load_cached(path, key) if path is not None else None
        if cached is not None:
            values, origin, spacing = cached
        else:
            values = compute_sdf_values(mesh, origin, spacing, shape)
            if path is not None:
                try:
                    atomic_save_npz(
                        path,
                        values=values,
                        origin=origin,
                        spacing=np.float64(spacing),
                        key=np.array(key),
                    )
                except OSError as exc:  # the cache is an optimisation; carry on without it
                    warnings.warn(f"could not write SDF cache {path}: {exc}", stacklevel=2)
        return cls(torch.as_tensor(values, dtype=dtype), origin, spacing, name=mesh.name)

    # ------------------------------------------------------------------ info
    @property
    def shape(self) -> tuple[int, int, int]:
        """Samples per axis (nx, ny, nz)."""
        return tuple(self.values.shape)  # type: ignore[return-value]

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float64 minimum and maximum grid corner in metres."""
        o = self.origin.detach().cpu().double().numpy()
        n = np.asarray(self.shape, dtype=np.float64) - 1.0
        return np.stack([o, o + n * float(self.spacing)])

    def extra_repr(self) -> str:
        return f"name={self.name!r}, shape={self.shape}, spacing={float(self.spacing):.4g} m"

    # ------------------------------------------------------------------ queries
    def query(self, points: torch.Tensor) -> torch.Tensor:
        """Signed distance (metres, negative inside) at ``points``, differentiable in them.

        Args:
            points: (..., 3) positions in metres; cast to the grid's dtype and device.

        Returns:
            (...,) interpolated signed distances.
        """
        g, top, batch = self._grid_index(torch.as_tensor(points))
        gc = torch.minimum(torch.maximum(g, torch.zeros_like(top)), top)
        inside_value = self._interpolate(gc, top)

        # Distance from the point to the grid box (zero inside the box). clamp_min keeps
        # the sqrt gradient finite where the distance is zero.
        diff = (g - gc) * self.spacing
        sq = (diff * diff).sum(dim=-1)
        box_dist = torch.where(sq > 0, torch.sqrt(sq.clamp_min(1e-30)), torch.zeros_like(sq))
        return (inside_value + box_dist).reshape(batch)

    def _grid_index(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Size]:
        """(N, 3) continuous grid indices of (..., 3) points, the last index per axis, and the
        points' batch shape."""
        if p.shape[-1:] != (3,):
            raise ValueError(f"points must have shape (..., 3), got {tuple(p.shape)}")
        vals = self.values
        p = p.to(dtype=vals.dtype, device=vals.device)
        batch = p.shape[:-1]
        nx, ny, nz = vals.shape
        top = torch.tensor([nx - 1, ny - 1, nz - 1], dtype=vals.dtype, device=vals.device)
        return (p.reshape(-1, 3) - self.origin) / self.spacing, top, batch

    def _interpolate(self, g: torch.Tensor, top: torch.Tensor) -> torch.Tensor:
        """(N,) trilinear values at (N, 3) grid indices inside the box.

        By grid_sample (one fused kernel, differentiable in the points): with
        align_corners=True, -1 and +1 are the centres of the first and last samples; its
        (x, y, z) grid axes are the input's (W, H, D), i.e. our (z, y, x)."""
        unit = (g * (2.0 / top) - 1.0).flip(-1).reshape(1, 1, 1, -1, 3)
        return F.grid_sample(
            self.values[None, None], unit, mode="bilinear", padding_mode="border",
            align_corners=True,
        ).reshape(-1)  # fmt: skip

    def query_in_box(self, points: torch.Tensor, fill: float = float("inf")) -> torch.Tensor:
        """:meth:`query`'s values (the same numbers) at the points inside the grid's box, and
        ``fill`` at the others, without interpolating those (not differentiable).

        For a grid built with ``padding`` around the mesh, a point outside the box is at least
        ``padding`` from the surface: callers that only act on points nearer than that (the
        contact refinement's reach, the contact threshold) get the same decisions for much
        less work, as most of a sequence's hand vertices are far from the object.
        """
        g, top, batch = self._grid_index(torch.as_tensor(points).detach())
        inside = ((g >= 0) & (g <= top)).all(dim=-1)
        out = torch.full((g.shape[0],), float(fill), dtype=g.dtype, device=g.device)
        if bool(inside.any()):
            out[inside] = self._interpolate(g[inside], top)
        return out.reshape(batch)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`query`."""
        return self.query(points)

    def gradient(self, points: torch.Tensor, create_graph: bool = False) -> torch.Tensor:
        """(..., 3) gradient of the interpolated distance w.r.t. ``points`` (..., 3).

        With ``create_graph=True`` the result is itself differentiable (w.r.t. ``points`` when
        they require grad).
        """
        with torch.enable_grad():
            p = torch.as_tensor(points).to(dtype=self.values.dtype, device=self.values.device)
            if not (create_graph and p.requires_grad):
                p = p.detach().requires_grad_(True)
            d = self.query(p)
            (grad,) = torch.autograd.grad(d.sum(), p, create_graph=create_graph)
        return grad
