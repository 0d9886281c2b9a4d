"""The simulated plant: deposition along the torch's actual motion, with a surface state carried layer to
layer (docs/simulation.md).

Per layer, on a grid along its weld curve (arc length s from arc on):

    e_new(s) = e_prev(s) + dh(s) + edge(s) + noise(s) + levelling (mean(e_prev) - e_prev(s))

e: elevation of the top along the layer's build direction, relative to the layer's target curve point;
e_prev: the top the bead is laid on (the previous layer's deposited top, or the plate);
dh = pool-smoothed f_true(v) (1 + drift): f_true(v) = e^{b'} v^{a'} with the plant's own coefficients,
v the torch speed actually travelled over each grid cell (from the retimed trajectory's t and s);
edge: a hump at arc on and a dip at arc off (raised cosines over their lengths); noise: Gaussian-filtered
white noise (STD noise_mm, correlation length noise_correlation_mm), seeded per layer; the sum is
clipped at zero (a bead adds material, never removes it). The bead is
bead_width wide with a parabolic crown; the scanner sees the latest layer's top, the part's sides and the
plate (`PartSurface.mesh`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Optional

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..deps import open3d
from ..errors import InvalidInput
from ..process.deposition import DepositionModel
from ..scanning.profile import HeightProfile, PathFrame
from ..slicing.layer import Layer
from ..units import MM, frozen_array
from ..scenario import EDGE_SHAPES, PlantSpec, ScenarioSpec


@dataclass(frozen=True, eq=False)
class TorchMotion:
    """Where the torch is along the weld path over time: t (k,) s, s (k,) m (non-decreasing). A retimed
    `Trajectory` of a weld has the same two attributes and can be passed instead."""

    t: np.ndarray
    s: np.ndarray

    @classmethod
    def constant_speed(cls, length: float, speed: float, acceleration: float = 1.0, samples: int = 400) -> "TorchMotion":
        """A rest-to-rest motion over `length` (m) at `speed` (m/s) with trapezoidal ramps (m/s^2)."""
        ramp = speed / acceleration
        d_ramp = min(0.5 * speed * ramp, length / 2)
        v = min(speed, np.sqrt(acceleration * length))
        t_ramp = v / acceleration
        t_cruise = max(0.0, (length - 2 * d_ramp) / v) if v == speed else 0.0
        total = 2 * t_ramp + t_cruise
        t = np.linspace(0.0, total, samples)
        s = np.where(t < t_ramp, 0.5 * acceleration * t**2,
                     np.where(t < t_ramp + t_cruise, 0.5 * acceleration * t_ramp**2 + v * (t - t_ramp),
                              length - 0.5 * acceleration * np.maximum(total - t, 0.0) ** 2))
        return cls(t, np.clip(s, 0.0, length))


@dataclass(frozen=True, eq=False)
class DepositedLayer:
    """Ground truth of one deposited layer on its grid: s (n,) m along the weld curve from arc on;
    deviation (n,) m: the actual top along the build direction minus the target; deposited (n,) m: the
    bead height laid; speed (n,) m/s: torch speed seen; width m; crown m."""

    layer: Layer
    s: np.ndarray
    deviation: np.ndarray
    deposited: np.ndarray
    speed: np.ndarray
    width: float
    crown: float
    frame: PathFrame = field(repr=False)

    @property
    def index(self) -> int:
        return self.layer.index

    def deviation_at(self, s) -> np.ndarray:
        """Top minus target (m) along the build direction at path positions s (m)."""
        s = np.asarray(s, dtype=float)
        if self.layer.closed:
            return np.interp(s, self.s, self.deviation, period=self.frame.length)
        return np.interp(s, self.s, self.deviation)

    def height_at(self, s) -> np.ndarray:
        """Height of the top above the plate (m) as HeightProfile defines it: target z + deviation."""
        points, _ = self.frame.at(np.asarray(s, dtype=float))
        return points[:, 2] + self.deviation_at(s)

    def top_points(self) -> np.ndarray:
        """(n, 3) m: the crest of the bead on the grid, in the part frame."""
        return self.frame.points + self.deviation[:, None] * self.frame.normals

    def profile(self, positions=None, edge_length: float = 7.5e-3, bin_width: float = 1e-3) -> HeightProfile:
        """The ground truth as a HeightProfile: the crest height at `positions` (m; default bin centres
        every bin_width)."""
        if positions is None:
            n = max(1, int(round(self.frame.length / bin_width)))
            edges = np.linspace(0.0, self.frame.length, n + 1)
            positions = 0.5 * (edges[1:] + edges[:-1])
        return HeightProfile.from_heights(self.layer, positions, self.height_at(positions), edge_length=edge_length)


@dataclass(frozen=True, eq=False)
class PartSurface:
    """The part as deposited so far (ground truth, part frame): its layers in order. `mesh()` is what the
    scanner sees: the latest layer's crowned top, the part's sides down to the plate, and the plate."""

    layers: tuple[DepositedLayer, ...] = ()
    plate_half_size: float = 0.25

    @property
    def top(self) -> Optional[DepositedLayer]:
        return self.layers[-1] if self.layers else None

    def top_of(self, region: int) -> Optional[DepositedLayer]:
        """The latest deposited layer of a region of the part (None before its first)."""
        return next((done for done in reversed(self.layers) if done.layer.region == region), None)

    @property
    def tops(self) -> tuple[DepositedLayer, ...]:
        """The latest deposited layer of every region."""
        return tuple(self.top_of(r) for r in sorted({done.layer.region for done in self.layers}))

    def mesh(self, across: int = 9) -> tuple[np.ndarray, np.ndarray]:
        """Triangle mesh (vertices (V, 3) m, triangles (T, 3)) of the visible surface: the plate and, for every
        region, its latest layer's crowned top with the sides down to the plate."""
        h = self.plate_half_size
        verts = [np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])]
        tris = [np.array([[0, 1, 2], [0, 2, 3]])]
        base = 4
        for top in self.tops:
            f = top.frame
            n = len(f.s)
            d = np.linspace(-top.width / 2, top.width / 2, across)
            drop = top.crown * (2 * d / top.width) ** 2
            crest = f.points + top.deviation[:, None] * f.normals
            cap = crest[:, None, :] + d[None, :, None] * f.across[:, None, :] - drop[None, :, None] * f.normals[:, None, :]
            foot = cap.copy()
            foot[..., 2] = 0.0  # the sides go straight down to the plate
            grid = np.concatenate([foot[:, :1], cap, foot[:, -1:]], axis=1)  # (n, across + 2, 3)
            m = grid.shape[1]
            verts.append(grid.reshape(-1, 3))
            rows = n if top.layer.closed else n - 1
            i, j = np.meshgrid(np.arange(rows), np.arange(m - 1), indexing="ij")
            a = base + i * m + j
            b = base + ((i + 1) % n) * m + j
            tris.append(np.concatenate([np.stack([a, b, a + 1], -1).reshape(-1, 3),
                                        np.stack([a + 1, b, b + 1], -1).reshape(-1, 3)]))
            if not top.layer.closed:  # end faces: fan from the cross-section to its foot line
                for row in (0, n - 1):
                    first = base + row * m
                    ring = np.arange(first, first + m)
                    tris.append(np.stack([np.full(m - 2, ring[0]), ring[1:-1], ring[2:]], -1))
            base += n * m  # the next region's vertices follow this one's
        return np.concatenate(verts), np.concatenate(tris)

    @cached_property
    def raycasting_scene(self):
        """open3d RaycastingScene of `mesh()` (built once per surface)."""
        o3d = open3d()
        vertices, triangles = self.mesh()
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(triangles.astype(np.uint32)))
        return scene

    def part_cloud(self, spacing: float = 0.5e-3) -> np.ndarray:
        """Points (N, 3) m on the part's outer surface (the visible mesh without the plate), about
        `spacing` apart: the final part's cloud for the distance to CAD."""
        if self.top is None:
            raise InvalidInput("part surface: nothing deposited yet")
        vertices, triangles = self.mesh()
        tri = vertices[triangles[2:]]
        area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
        rng = np.random.default_rng(0)
        count = rng.poisson(area / spacing**2)
        which = np.repeat(np.arange(len(tri)), count)
        u, v = rng.random((2, len(which)))
        flip = u + v > 1
        u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
        t = tri[which]
        return t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])


EXPONENTIAL_FOLDS = 3.0  # the exponential edge's length is this many e-folding lengths (5 % left at its end)
_EDGE_DRAWS = 11  # the edge factors' own random stream: seeded (seed, layer index, _EDGE_DRAWS)


def edge_shape(u, shape: str = "raised_cosine") -> np.ndarray:
    """An edge's profile at u = distance from its arc on / off point over its length (u >= 0): 1 at u = 0.
    raised_cosine: (1 + cos(pi u)) / 2 up to u = 1, then 0 (0.854 at u = 1/4, 0.5 at 1/2); linear: the ramp
    1 - u up to u = 1, then 0 (0.75 at 1/4, 0.5 at 1/2); exponential: exp(-3 u), the length three e-folding
    lengths (0.472 at 1/4, 0.223 at 1/2, 0.05 at 1; not cut off)."""
    u = np.asarray(u, dtype=float)
    if shape == "raised_cosine":
        return np.where(u < 1.0, 0.5 * (1.0 + np.cos(np.pi * np.clip(u, 0.0, 1.0))), 0.0)
    if shape == "linear":
        return np.clip(1.0 - u, 0.0, 1.0)
    if shape == "exponential":
        return np.exp(-EXPONENTIAL_FOLDS * np.maximum(u, 0.0))
    raise InvalidInput(f"edge shape {shape!r}: known: {', '.join(EDGE_SHAPES)}")


@dataclass(frozen=True)
class EdgeScales:
    """One layer's factors on the scenario's edges: arc on / off amplitude and length (1: as the scenario)."""

    start: float = 1.0
    stop: float = 1.0
    start_length: float = 1.0
    stop_length: float = 1.0


def _lognormal_factors(rng: np.random.Generator, relative_std: float, n: int) -> np.ndarray:
    """(n,) lognormal factors of mean 1 and STD relative_std (exactly 1 for 0): positive, so an edge keeps its
    sign and a length stays > 0."""
    sigma2 = np.log1p(relative_std**2)
    return np.exp(np.sqrt(sigma2) * rng.standard_normal(n) - 0.5 * sigma2)


def edge_scales(spec: PlantSpec, seed: int, layer_index: int, forward: Optional[bool] = None) -> EdgeScales:
    """The edge factors of one layer: lognormal random factors (edge_amplitude_variation on the arc on and off
    amplitudes, edge_length_variation on their lengths, four independent draws from a generator seeded by
    (seed, layer index, its own stream): independent of call order and of the deposition noise), times
    1 + edge_direction_asymmetry on both amplitudes if `forward`, 1 - it if not (None: no direction)."""
    rng = np.random.default_rng([seed, layer_index, _EDGE_DRAWS])
    start, stop = _lognormal_factors(rng, spec.edge_amplitude_variation, 2)
    start_length, stop_length = _lognormal_factors(rng, spec.edge_length_variation, 2)
    if forward is not None:
        direction = 1.0 + spec.edge_direction_asymmetry if forward else 1.0 - spec.edge_direction_asymmetry
        start, stop = start * direction, stop * direction
    return EdgeScales(float(start), float(stop), float(start_length), float(stop_length))


def edge_profile(spec: PlantSpec, s: np.ndarray, length: float, scales: EdgeScales = EdgeScales()) -> np.ndarray:
    """The edge effect (m) at path positions s (m) of a weld `length` (m) long: arc_start_mm at arc on and
    arc_stop_mm at arc off, decaying in edge_shape over arc_start_length_mm / arc_stop_length_mm, times the
    layer's `scales`."""
    start = spec.arc_start_mm * MM * scales.start * edge_shape(s / (spec.arc_start_length_mm * MM * scales.start_length),
                                                               spec.edge_shape)
    stop = spec.arc_stop_mm * MM * scales.stop * edge_shape((length - s) / (spec.arc_stop_length_mm * MM * scales.stop_length),
                                                            spec.edge_shape)
    return start + stop


def travel_direction(layer: Layer) -> np.ndarray:
    """(3,) the way a layer is welded: its start-to-end chord for an open layer; for a closed loop its vector
    area (sum of (p_i - c) x (p_i+1 - p_i) / 2, along the build direction for a counter-clockwise loop)."""
    points = np.asarray(layer.points)
    if not layer.closed:
        return points[-1] - points[0]
    rel = points - points.mean(axis=0)
    return 0.5 * np.cross(rel, np.roll(rel, -1, axis=0)).sum(axis=0)


def correlated_noise(rng: np.random.Generator, n: int, spacing: float, std: float, correlation: float) -> np.ndarray:
    """(n,) Gaussian noise of STD `std` whose correlation length (Gaussian kernel sigma) is `correlation`
    (same unit as spacing)."""
    if std == 0 or n == 0:
        return np.zeros(n)
    sigma = correlation / spacing
    pad = int(4 * sigma) + 1
    white = rng.standard_normal(n + 2 * pad)
    kernel = np.exp(-0.5 * (np.arange(-pad, pad + 1) / max(sigma, 1e-9)) ** 2)
    kernel /= np.sqrt(np.sum(kernel**2))
    return std * np.convolve(white, kernel, mode="valid")[:n]


class SimulatedPlant:
    """The welding process stand-in: holds the part's true surface and deposits layers on it.

    model: the library model of the material and feed (the plant perturbs it into its own true model);
    spec: the scenario's plant parameters; bead_width (m): default for spec.bead_width_mm.
    """

    def __init__(self, model: DepositionModel, spec: PlantSpec, bead_width: float = 4e-3, seed: int = 0):
        self.model, self.spec, self.seed = model, spec, seed
        self.a_true = model.a * spec.a_scale
        self.b_true = model.b + spec.b_offset
        self.width = (spec.bead_width_mm * MM) if spec.bead_width_mm else bead_width
        self.surface = PartSurface()

    @classmethod
    def from_scenario(cls, scenario: ScenarioSpec, model: DepositionModel, bead_width: float = 4e-3) -> "SimulatedPlant":
        return cls(model, scenario.plant, bead_width, scenario.seed)

    def true_height_mm(self, speed_mm_s) -> np.ndarray:
        """The plant's true deposition f_true(v) (mm) at torch speeds (mm/s), before edges, drift, noise."""
        v = np.maximum(np.asarray(speed_mm_s, dtype=float), self.spec.min_speed_mm_s)
        return np.exp(self.b_true + self.a_true * np.log(v))

    def deposit(self, layer: Layer, motion) -> DepositedLayer:
        """Weld `layer` with the torch moving as `motion` (a weld Trajectory or a TorchMotion: t and s along
        the layer's weld path from arc on); the part's surface grows by the new layer, which is returned."""
        spec = self.spec
        grid = spec.grid_spacing_mm * MM
        frame = PathFrame(layer, grid)
        s = frame.s
        n = len(s)
        if n < 3:
            raise InvalidInput(f"plant: layer {layer.index} is shorter than three grid cells")
        speed = self._cell_speeds(layer, motion, s)
        e_prev = self._support(frame, layer.region)
        # a closed loop's last grid point is its first (the seam, where arc on and arc off meet): the layer is
        # laid on the periodic grid without it (so the pool smooths across the seam and the hump and the crater
        # meet there once) and the seam's values are repeated at the end
        m = n - 1 if layer.closed else n
        if layer.closed:
            speed = speed.copy()
            speed[0] = speed[-1] = 0.5 * (speed[0] + speed[-1])  # the seam cell is both half cells
        drift_layers = layer.level if spec.drift_layers is None else min(layer.level, spec.drift_layers)
        dh = self.true_height_mm(speed[:m] / MM) * MM * (1.0 + spec.drift_per_layer * drift_layers) / layer.stepover
        pool = self.width / grid / 2  # the weld pool spreads the deposit over about a bead width
        dh = gaussian_filter1d(dh, pool, mode="wrap" if layer.closed else "nearest")
        edge = edge_profile(spec, s[:m], frame.length, self.edge_scales(layer))
        if layer.closed:  # the crater before the seam and the hump after it are one weld pool
            edge = gaussian_filter1d(edge, pool, mode="wrap")
        rng = np.random.default_rng([self.seed, layer.index])
        noise = correlated_noise(rng, n, grid, spec.noise_mm * MM, spec.noise_correlation_mm * MM)[:m]
        levelling = spec.levelling * (e_prev[:m].mean() - e_prev[:m])
        deposited = np.maximum(dh + edge + noise + levelling, 0.0)  # a bead cannot take material away
        if layer.closed:
            deposited = np.append(deposited, deposited[0])
            e_prev = np.append(e_prev[:m], e_prev[0])
        done = DepositedLayer(layer, frozen_array(s), frozen_array(e_prev + deposited), frozen_array(deposited),
                              frozen_array(speed), self.width, spec.bead_crown_mm * MM, frame)
        self.surface = PartSurface(self.surface.layers + (done,), self.surface.plate_half_size)
        return done

    def edge_scales(self, layer: Layer) -> EdgeScales:
        """The edge factors of `layer` (see `edge_scales`): it is welded forward if its travel direction
        (`travel_direction`) points the way of its region's first layer on this plant (itself if none yet)."""
        first = next((done.layer for done in self.surface.layers if done.layer.region == layer.region), layer)
        forward = float(np.dot(travel_direction(layer), travel_direction(first))) >= 0.0
        return edge_scales(self.spec, self.seed, layer.index, forward)

    def _cell_speeds(self, layer: Layer, motion, s: np.ndarray) -> np.ndarray:
        """Torch speed (m/s) at each grid position: the length of the cell around it over the time spent."""
        t, sp = np.asarray(motion.t, dtype=float), np.asarray(motion.s, dtype=float)
        if t.ndim != 1 or sp.shape != t.shape or len(t) < 2 or np.any(np.diff(sp) < -1e-12) or np.any(np.diff(t) < 0):
            raise InvalidInput(f"plant: layer {layer.index}: motion needs increasing t and non-decreasing s arrays")
        length = s[-1]
        if abs(sp[-1] - length) > max(1e-3, 0.02 * length) or abs(sp[0]) > 1e-3:
            raise InvalidInput(f"plant: layer {layer.index}: the motion covers {sp[0]:.4f}..{sp[-1]:.4f} m, the layer "
                               f"is {length:.4f} m long (is this the weld trajectory of this layer?)")
        moving = np.concatenate([[True], np.diff(sp) > 0])
        sp, t = sp[moving], t[moving]
        mid = np.concatenate([[s[0]], 0.5 * (s[1:] + s[:-1]), [s[-1]]])
        times = np.interp(mid, sp, t)
        return np.diff(mid) / np.maximum(np.diff(times), 1e-9)

    def _support(self, frame: PathFrame, region: int = 0) -> np.ndarray:
        """Elevation (m) of the surface the new bead lies on, along the new layer's build direction,
        relative to its target points: the top of the region's previous layer, or the plate (z = 0)."""
        below = self.surface.top_of(region)
        points, normals = frame.points, frame.normals
        if below is None:
            return -points[:, 2] / np.maximum(normals[:, 2], 1e-6)
        s_prev, _, e_rel, _ = below.frame.coordinates(points)
        return below.deviation_at(s_prev) - e_rel
