"""The helix of continuous mode deposited cell by cell as the torch travels it, with the plant's physics
(`SimulatedPlant`'s true model, drift per turn, one arc on and one arc off at the helix ends in the scenario's
edge shape and per-layer edge factors, correlated noise, pool smoothing, levelling against the turn below),
and the local ray-casting surface the scanner sees around one chunk (`waamopt.loop.continuous` runs them).
"""

from __future__ import annotations

import math
from typing import Optional

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..deps import open3d
from ..scanning.profile import PathFrame
from ..slicing.layer import Layer
from ..units import MM
from .plant import DepositedLayer, PartSurface, correlated_noise, edge_profile, edge_scales


class HelixPlant:
    """The helix deposited cell by cell along its path (see the module docstring); `top` (n,) m: the true
    top's elevation along the build direction relative to the helix target, NaN until laid."""

    def __init__(self, plant, helix: Layer, turn: float):
        spec = plant.spec
        self.plant, self.helix, self.spec = plant, helix, spec
        self.grid = spec.grid_spacing_mm * MM
        self.frame = PathFrame(helix, self.grid)
        s = self.frame.s
        self.s, self.n, self.length = s, len(s), float(self.frame.length)
        self.K = max(1, int(round(turn / self.grid)))  # cells per turn
        self.turn = self.K * self.grid
        below = plant.surface.top
        points, normals = self.frame.points, self.frame.normals
        if below is None:
            self.base = -points[:, 2] / np.maximum(normals[:, 2], 1e-6)
        else:
            s_prev, _, e_rel, _ = below.frame.coordinates(points)
            self.base = below.deviation_at(s_prev) - e_rel
        rng = np.random.default_rng([plant.seed, helix.index])
        self.noise = correlated_noise(rng, self.n, self.grid, spec.noise_mm * MM, spec.noise_correlation_mm * MM)
        self.edge = edge_profile(spec, s, self.length, edge_scales(spec, plant.seed, helix.index))  # one weld: no direction
        turns = np.floor(s / self.turn)
        layers = helix.index + turns
        if spec.drift_layers is not None:
            layers = np.minimum(layers, spec.drift_layers)
        self.drift = 1.0 + spec.drift_per_layer * layers
        self.sigma = plant.width / self.grid / 2  # the pool, in cells
        self.pad = int(4 * self.sigma) + 1
        self.speed = np.full(self.n, np.nan)
        self.support = np.full(self.n, np.nan)
        self.top = np.full(self.n, np.nan)
        self.laid = 0  # cells [0, laid) are final
        self.travelled = 0  # cells [0, travelled) have their speed

    def travel(self, s0: float, s1: float, speed: float) -> None:
        """The torch moved from s0 to s1 (m) at `speed` (m/s)."""
        i0, i1 = int(math.ceil(s0 / self.grid - 1e-9)), int(math.ceil(s1 / self.grid - 1e-9))
        self.speed[i0:min(i1, self.n)] = speed
        self.travelled = max(self.travelled, min(i1, self.n))

    def lay(self, torch: float, final: bool = False) -> None:
        """Lay the cells the torch (at `torch` m) has left behind its pool (all if `final`)."""
        j1 = self.n if final else min(self.n, int(torch / self.grid) - self.pad)
        j0 = self.laid
        if j1 <= j0:
            return
        idx = np.arange(j0, j1)
        support = self._under(idx)
        self.support[idx] = support
        lo, hi = max(0, j0 - self.pad), min(self.n, j1 + self.pad)
        v = np.nan_to_num(self.speed[lo:hi], nan=float(np.nanmean(self.speed[lo:hi])) if np.isfinite(self.speed[lo:hi]).any() else 1.0)
        dh = self.plant.true_height_mm(v / MM) * MM * self.drift[lo:hi]
        dh = gaussian_filter1d(dh, self.sigma, mode="nearest")[j0 - lo : j1 - lo]
        window = np.array([np.mean(self.support[max(0, j - self.K):j + 1]) for j in idx]) if self.spec.levelling else 0.0
        levelling = self.spec.levelling * (window - support)
        self.top[idx] = support + np.maximum(dh + self.edge[idx] + self.noise[idx] + levelling, 0.0)
        self.laid = j1

    def surface_under(self, key: np.ndarray) -> np.ndarray:
        """True elevation (m) of the surface the torch will weld on at path positions `key` (m), relative to
        the helix target there: the base on the first turn, else the top laid one turn back (NaN if not yet)."""
        return self._under(np.clip(np.rint(np.asarray(key) / self.grid).astype(np.int64), 0, self.n - 1))

    def _under(self, j: np.ndarray) -> np.ndarray:
        """Elevation (m) of what cells `j` lie on, relative to their target points: the base on the first
        turn, else the top laid one turn back, along their build directions."""
        out = self.base[j].copy()
        above = j >= self.K
        if above.any():
            jj, p, n = j[above], self.frame.points, self.frame.normals
            below = p[jj - self.K] + self.top[jj - self.K, None] * n[jj - self.K]
            out[above] = np.einsum("ij,ij->i", n[jj], below - p[jj])
        return out

    def strip(self, start: float, end: float) -> Optional[DepositedLayer]:
        """The laid helix over path positions [start, end] m (clipped to what is laid) as a DepositedLayer,
        or None if nothing of it is laid."""
        j0 = max(0, int(math.floor(start / self.grid)))
        j1 = min(self.laid - 1, int(math.ceil(end / self.grid)))
        if j1 - j0 < 2:
            return None
        sub = Layer(self.helix.index, self.frame.points[j0:j1 + 1], self.frame.normals[j0:j1 + 1],
                    np.ones(j1 + 1 - j0), helical=True)
        frame = PathFrame(sub, self.grid)
        s = frame.s + self.s[j0]
        deviation = np.interp(s, self.s[j0:j1 + 1], self.top[j0:j1 + 1])
        deposited = np.interp(s, self.s[j0:j1 + 1], self.top[j0:j1 + 1] - self.support[j0:j1 + 1])
        speed = np.interp(s, self.s[j0:j1 + 1], self.speed[j0:j1 + 1])
        return DepositedLayer(sub, frame.s, deviation, deposited, speed, self.plant.width, self.spec.bead_crown_mm * MM,
                              frame)

    def deposited_layer(self, start: float = 0.0) -> DepositedLayer:
        """The helix (from path position `start` m on) as a plant DepositedLayer."""
        keep = self.s >= start - 1e-12
        arc = self.helix.arclength
        inside = arc >= start - 1e-12
        sub = Layer(self.helix.index, self.helix.points[inside], self.helix.normals[inside], self.helix.thickness[inside],
                    helical=True)
        frame = PathFrame(sub, self.grid)
        s = frame.s
        deviation = np.interp(s + (self.s[keep][0] if keep.any() else 0.0), self.s, self.top)
        deposited = np.interp(s + self.s[keep][0], self.s, self.top - self.support)
        speed = np.interp(s + self.s[keep][0], self.s, np.nan_to_num(self.speed))
        return DepositedLayer(sub, s, deviation, deposited, speed, self.plant.width, self.spec.bead_crown_mm * MM, frame)


class LocalSurface:
    """What the scanner sees around one chunk, as a ray-casting scene: the given deposited layers' meshes
    (crowned top, sides down to the plate, end faces; `PartSurface.mesh`) and the plate."""

    def __init__(self, layers, plate_half_size: float, base_mesh=None):
        meshes = [base_mesh] if base_mesh is not None else []
        meshes += [PartSurface((layer,), plate_half_size).mesh() for layer in layers]
        if not meshes:
            meshes = [PartSurface((), plate_half_size).mesh()]
        vertices, triangles, offset = [], [], 0
        for v, f in meshes:
            vertices.append(v)
            triangles.append(f + offset)
            offset += len(v)
        o3d = open3d()
        self.raycasting_scene = o3d.t.geometry.RaycastingScene()
        self.raycasting_scene.add_triangles(o3d.core.Tensor(np.concatenate(vertices).astype(np.float32)),
                                            o3d.core.Tensor(np.concatenate(triangles).astype(np.uint32)))
