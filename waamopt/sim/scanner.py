"""The simulated laser line scanner: a scan trajectory (R2 + S1 over time) and the part's true surface ->
the same `Scan` a real acquisition writes (timestamped profiles in the scanner frame + joint logs).

Per profile (at rate_hz): the scanner pose relative to the part from the cell's FK at the capture time, the
laser fan (the sensor's opening angle from its apex) ray-cast against the surface mesh (open3d), occlusion
as seen from the triangulation camera, range noise, spatter (isolated samples and small clusters read
closer to the scanner), dropped samples and profiles, and the sensor's standoff window (no return outside
it). Profile timestamps lag the capture by the true latency (latency_ms + latency_error_ms) while the Scan
declares latency_ms; the joint log runs on its own rate with a clock offset, jitter, duplicated samples and
encoder (pulse) resolution. The rays are cast from the true cell (the nominal cell with the scenario's
base_pose_error); the joint log and the Scan name the nominal cell, which the processing chain registers with.
"""

from __future__ import annotations


import numpy as np
from scipy.spatial.transform import Rotation

from ..cell.model import Cell
from ..deps import open3d
from ..errors import InvalidInput
from ..scanning.register import needed_groups
from ..scanning.scan import JointLog, LaserSensor, Scan
from ..units import MM
from .plant import PartSurface
from ..scenario import ScannerSpec


class SimulatedScanner:
    """A laser line scanner on the cell's scanner frame looking at a PartSurface in the part frame."""

    def __init__(self, cell: Cell, spec: ScannerSpec = ScannerSpec(), seed: int = 0, sensor: LaserSensor = LaserSensor(),
                 scanner_frame: str = "R2.scanner", part_frame: str = "S1.tcp"):
        self.cell, self.spec, self.seed, self.sensor = cell, spec, seed, sensor
        self.scanner_frame, self.part_frame = scanner_frame, part_frame
        self.groups = needed_groups(cell, (scanner_frame, part_frame))
        self.true_cell = self._true_cell()  # built once per scanner; a wrong base_pose_error fails here

    def _true_cell(self) -> Cell:
        """The cell the rays are cast from: `cell` with spec.base_pose_error on its group bases (the cell
        itself without errors; the nominal cell is not changed)."""
        errors = self.spec.base_pose_error
        if not errors:
            return self.cell
        moves = {}
        for name, error in errors.items():
            key = f"scanner.base_pose_error.{name}"
            if name not in [g.name for g in self.cell.groups]:
                raise InvalidInput(f"{key}: cell {self.cell.name!r} has no group {name!r} "
                                   f"(groups: {', '.join(g.name for g in self.cell.groups)})")
            if name not in self.groups:
                raise InvalidInput(f"{key}: {name} moves neither the scanner nor the part (those are "
                                   f"{', '.join(self.groups)}); the plant deposits on the planned path, so its base "
                                   "error would show nowhere")
            X = np.eye(4)
            X[:3, :3] = Rotation.from_euler("xyz", error.rotation_deg, degrees=True).as_matrix()
            X[:3, 3] = np.asarray(error.translation_mm) * MM
            moves[name] = X
        return self.cell.with_base_errors(moves)

    def scan(self, trajectory, surface: PartSurface, layer: int, metadata: dict | None = None, *,
             window: tuple[float, float] | None = None, chunk: int | None = None) -> Scan:
        """Scan `surface` (anything with a `raycasting_scene`, e.g. a PartSurface) along `trajectory`
        (anything with `duration` (s) and `at(t)` -> (k, n_joints) rad, e.g. a retimed scan Trajectory),
        labelled as a scan of `layer`. `window` (t0, t1) s: only the profiles captured in [t0, t1) on the
        scanner's 1 / rate_hz clock of the trajectory's time (a chunk of a running acquisition; its joint
        log spans the window with the margin), `chunk` the chunk's number (its own random draws)."""
        spec, sensor = self.spec, self.sensor
        o3d = open3d()
        duration = float(trajectory.duration)
        if not np.isfinite(duration) or duration <= 0:
            raise InvalidInput(f"simulated scanner: layer {layer}: the scan trajectory has no duration")
        rng = np.random.default_rng([self.seed, layer, 7] + ([] if chunk is None else [int(chunk)]))
        if window is None:
            t0, t1 = 0.0, duration
            captured = np.arange(0.0, duration, 1.0 / spec.rate_hz)
        else:
            t0, t1 = (float(v) for v in window)
            if not (np.isfinite(t0) and np.isfinite(t1) and 0.0 <= t0 < t1):
                raise InvalidInput(f"simulated scanner: layer {layer}: window {window} s must be 0 <= t0 < t1")
            first, last = (int(np.ceil(v * spec.rate_hz - 1e-9)) for v in (t0, t1))
            captured = np.arange(first, last) * (1.0 / spec.rate_hz)
        captured = captured[rng.random(len(captured)) >= spec.profile_dropout]
        k, n = len(captured), spec.points_per_profile
        q = trajectory.at(captured)
        X_WC, X_WP = self.true_cell.pose(q, self.scanner_frame), self.true_cell.pose(q, self.part_frame)
        R_PC = np.einsum("kji,kjl->kil", X_WP[:, :3, :3], X_WC[:, :3, :3])
        p_PC = np.einsum("kji,kj->ki", X_WP[:, :3, :3], X_WC[:, :3, 3] - X_WP[:, :3, 3])
        # the fan in the scanner frame: rays from the apex, in the x-z plane
        theta = np.linspace(-sensor.half_angle, sensor.half_angle, n)
        u_c = np.column_stack([np.sin(theta), np.zeros(n), np.cos(theta)])
        apex = np.array([0.0, 0.0, sensor.apex])
        origins = p_PC + R_PC @ apex  # (k, 3)
        dirs = np.einsum("kij,nj->kni", R_PC, u_c)  # (k, n, 3)
        rays = np.concatenate([np.repeat(origins, n, axis=0), dirs.reshape(-1, 3)], axis=1).astype(np.float32)
        scene = surface.raycasting_scene
        t_hit = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
        hit = np.isfinite(t_hit)
        if spec.occlusion and hit.any():
            camera = p_PC + R_PC @ (np.asarray(spec.camera_offset_mm) * MM)  # (k, 3)
            idx = np.flatnonzero(hit)
            points = rays[idx, :3] + t_hit[idx, None] * rays[idx, 3:]
            to_cam = np.repeat(camera, n, axis=0)[idx] - points
            dist = np.linalg.norm(to_cam, axis=1)
            u = to_cam / dist[:, None]
            back = np.concatenate([points + 2e-5 * u, u], axis=1).astype(np.float32)
            t_back = scene.cast_rays(o3d.core.Tensor(back))["t_hit"].numpy()
            hit[idx[t_back < dist - 4e-5]] = False
        t_range = np.where(hit, t_hit, np.nan).reshape(k, n)
        t_range = t_range + rng.normal(0.0, spec.range_noise_mm * MM, t_range.shape)
        lo, hi = np.asarray(spec.spatter_range_mm) * MM
        isolated = rng.random(t_range.shape) < spec.spatter_fraction
        t_range[isolated] -= rng.uniform(lo, hi, int(isolated.sum()))
        for _ in range(rng.poisson(spec.spatter_blobs_per_s * (t1 - t0)) if k else 0):
            k0, j0 = rng.integers(k), rng.integers(n)
            rows = slice(k0, min(k, k0 + int(rng.integers(1, 4))))
            cols = slice(j0, min(n, j0 + int(rng.integers(4, 16))))
            t_range[rows, cols] -= rng.uniform(lo, hi) + rng.normal(0.0, 0.1 * MM, t_range[rows, cols].shape)
        t_range[rng.random(t_range.shape) < spec.dropout_fraction] = np.nan
        x_c = t_range * np.sin(theta)
        z_c = sensor.apex + t_range * np.cos(theta)
        X, Z = -x_c, z_c  # sensor sample (X, Z) <- scanner point (-X, 0, Z)
        outside = ~sensor.in_window(X, Z)
        X[outside], Z[outside] = np.nan, np.nan
        logs = self._joint_logs(trajectory, duration, rng, None if window is None else (t0, t1))
        declared, lag = spec.latency_ms * MM, (spec.latency_ms + spec.latency_error_ms) * MM
        meta = {"source": "waamopt.sim.SimulatedScanner", "seed": self.seed, "rate_hz": spec.rate_hz}
        meta.update(metadata or {})
        return Scan(layer, captured + lag, np.arange(k + 1, dtype=np.int64) * n, X.ravel(), Z.ravel(), logs,
                    cell=self.cell.name, latency=declared, metadata=meta)

    def _joint_logs(self, trajectory, duration: float, rng: np.random.Generator,
                    window: tuple[float, float] | None = None) -> tuple[JointLog, ...]:
        spec = self.spec
        if window is None:
            t_true = np.arange(-spec.margin_s, duration + spec.margin_s, 1.0 / spec.joint_rate_hz)
        else:  # a chunk: the log's own clock, from the margin before the window to the margin after it
            first = int(np.ceil((window[0] - spec.margin_s) * spec.joint_rate_hz - 1e-9))
            last = int(np.floor((window[1] + spec.margin_s) * spec.joint_rate_hz + 1e-9))
            t_true = np.arange(first, last + 1) * (1.0 / spec.joint_rate_hz)
        q = trajectory.at(np.clip(t_true, 0.0, duration))
        stamp = t_true + spec.joint_clock_offset_ms * MM + rng.normal(0.0, spec.joint_jitter_ms * MM, len(t_true))
        twice = np.flatnonzero(rng.random(len(t_true)) < spec.joint_duplicates)
        order = np.sort(np.concatenate([np.arange(len(t_true)), twice]))
        logs = []
        for name in self.groups:
            g = self.cell.group(name)
            per_rad = np.degrees([self.cell.joints[i].pulses_per_deg for i in g.indices])  # encoder resolution
            q_g = np.rint(q[:, g.start:g.stop] * per_rad) / per_rad
            logs.append(JointLog(name, stamp[order], q_g[order]))
        return tuple(logs)
