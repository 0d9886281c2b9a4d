"""Online adaptation of the deposition model: a recursive estimate of (a, b) in ln(dh) = a ln(v) + b from each
layer's measured deposition at the speeds actually welded.

Recursive least squares on theta = (a, b) in information form with forgetting towards the prior (stabilised
forgetting): before each layer the information I = P^-1 and the information vector I theta become
lambda I + (1 - lambda) I_0 and lambda I theta + (1 - lambda) I_0 theta_0 (lambda = `forgetting`, I_0 theta_0
the prior's). Old layers weigh less, and where the speeds do not excite the model (a nearly constant speed
identifies the height at that speed, hardly the slope a) the estimate and its uncertainty fall back to the
prior instead of winding up. Each layer's interior segments (farther than `zone` from arc on /
off, where the edge transients are not the model's) are its observations: y = ln(measured dh, mm) against
x = (ln(reached speed, mm/s), 1); the layer's observations together carry the information of
`effective_samples` independent ones of STD `observation_std` (neighbouring segments share the process noise).
The estimate is a DepositionModel with its covariance, so inversion, QP and edge learning use it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np

from ..errors import InvalidInput
from ..process import DepositionModel
from ..units import MM

A_BOUNDS = (-2.0, -0.05)  # the estimate of a stays physical: height falls with speed


@dataclass(frozen=True)
class AdaptationSettings:
    """prior_std_a, prior_std_b: the prior's STD about the library model (b in ln mm: 0.2 is about 20 % of
    height); forgetting (0, 1]: per layer (1: none); observation_std: STD of ln(dh) of one effective
    observation; effective_samples: independent observations a layer is worth; zone m: segments this close to
    arc on / off are left out; min_height m: a segment that deposited less is left out (a lost scan point)."""

    prior_std_a: float = 0.1
    prior_std_b: float = 0.2
    forgetting: float = 0.8
    observation_std: float = 0.05
    effective_samples: float = 4.0
    zone: float = 15e-3
    min_height: float = 0.2e-3

    def __post_init__(self):
        for name in ("prior_std_a", "prior_std_b", "observation_std", "effective_samples", "zone", "min_height"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInput(f"adaptation: {name} = {value} must be finite and > 0")
        if not 0 < self.forgetting <= 1:
            raise InvalidInput(f"adaptation: forgetting = {self.forgetting} must lie in (0, 1]")

    def as_json(self) -> dict:
        return dict(self.__dict__)


class ModelEstimate:
    """The recursive estimate of the deposition model (module docstring), starting at `prior`."""

    def __init__(self, prior: DepositionModel, settings: AdaptationSettings = AdaptationSettings()):
        self.prior, self.settings = prior, settings
        self.prior_covariance = np.diag([settings.prior_std_a ** 2, settings.prior_std_b ** 2])
        self.theta = np.array([prior.a, prior.b])
        self.covariance = self.prior_covariance.copy()
        self.layers = 0.0  # layers that contributed (the sum of the updates' weights)
        self.updates = 0  # updates booked
        self.log_speed = math.nan  # ln(mm/s): the mean of the last layer's speeds (where the height is known best)

    @property
    def model(self) -> DepositionModel:
        """The current estimate as a DepositionModel (the prior's range; covariance_ab: the estimate's)."""
        if self.updates == 0:
            return self.prior
        return replace(self.prior, a=float(self.theta[0]), b=float(self.theta[1]), covariance_ab=self.covariance.copy(),
                       rmse_mm=None, n_points=None, source=f"{self.prior.source} (adapted online over {self.layers:.3g} layers)")

    def update(self, speeds: np.ndarray, heights: np.ndarray, centres: np.ndarray, length: float,
               weight: float = 1.0) -> bool:
        """Book one layer: the speeds reached (m/s) and heights deposited (m, NaN: not measured) at its
        segments' centres (m from arc on) on a weld path `length` (m) long. `weight` (0, 1]: the share of a
        layer the observations are (one pass of a level of several, a stretch of a helix turn): the
        forgetting is lambda^weight and the information weight x a layer's, so a level welded in several
        passes (or a helix turn in several updates) counts as one layer. False if it had no usable interior
        segment (nothing changes)."""
        if not (math.isfinite(weight) and 0 < weight <= 1):
            raise InvalidInput(f"model estimate: weight = {weight} must lie in (0, 1]")
        s = self.settings
        v, dh, c = (np.asarray(x, dtype=float) for x in (speeds, heights, centres))
        use = np.isfinite(dh) & (dh > s.min_height) & np.isfinite(v) & (v > 0)
        interior = use & (c >= s.zone) & (c <= length - s.zone)
        use = interior if interior.sum() >= 2 else use & (c >= 7.5e-3) & (c <= length - 7.5e-3)
        if use.sum() < 2:
            return False
        X = np.column_stack([np.log(v[use] / MM), np.ones(int(use.sum()))])
        y = np.log(dh[use] / MM)
        lam = s.forgetting ** weight
        prior_info = np.linalg.inv(self.prior_covariance)
        prior_theta = np.array([self.prior.a, self.prior.b])
        info = lam * np.linalg.inv(self.covariance) + (1.0 - lam) * prior_info  # forgetting towards the prior
        vector = lam * np.linalg.solve(self.covariance, self.theta) + (1.0 - lam) * prior_info @ prior_theta
        worth = weight * s.effective_samples / (len(y) * s.observation_std ** 2)  # the layer is worth that many
        info = info + worth * X.T @ X
        theta = np.linalg.solve(info, vector + worth * X.T @ y)
        theta[0] = float(np.clip(theta[0], *A_BOUNDS))
        self.theta = theta
        covariance = np.linalg.inv(info)
        self.covariance = 0.5 * (covariance + covariance.T)
        self.layers += weight
        self.updates += 1
        self.log_speed = float(np.mean(X[:, 0]))
        return True

    def summary(self) -> dict:
        """The estimate for summary.json: a, b, their STDs, the layers it used, the prior's a, b, and at the
        last layer's speed the height it predicts with its relative STD (a and b are correlated: the height
        at the speeds welded is known far better than either)."""
        se = np.sqrt(np.diag(self.covariance))
        out = {"a": round(float(self.theta[0]), 6), "b": round(float(self.theta[1]), 6),
               "std_a": round(float(se[0]), 6), "std_b": round(float(se[1]), 6),
               "layers": round(self.layers, 3), "updates": self.updates,
               "prior_a": self.prior.a, "prior_b": self.prior.b}
        if math.isfinite(self.log_speed):
            x = np.array([self.log_speed, 1.0])
            out.update(speed_mm_s=round(math.exp(self.log_speed), 4),
                       height_mm=round(math.exp(float(x @ self.theta)), 4),
                       height_std_pct=round(100 * math.sqrt(float(x @ self.covariance @ x)), 3))
        return out

    # ----- state --------------------------------------------------------------------------------------
    def state(self) -> dict:
        return {"theta": self.theta.tolist(), "covariance": self.covariance.tolist(), "layers": self.layers,
                "updates": self.updates,
                "log_speed": None if not math.isfinite(self.log_speed) else self.log_speed}

    def restore(self, state: Optional[dict]) -> None:
        if not state:
            return
        theta, cov = np.array(state["theta"], dtype=float), np.array(state["covariance"], dtype=float)
        if theta.shape != (2,) or cov.shape != (2, 2) or not (np.isfinite(theta).all() and np.isfinite(cov).all()):
            raise InvalidInput(f"model estimate: stored state {state!r} is not (a, b) with a 2 x 2 covariance")
        self.theta, self.covariance, self.layers = theta, cov, float(state["layers"])
        self.updates = int(state.get("updates", round(self.layers)))
        self.log_speed = math.nan if state.get("log_speed") is None else float(state["log_speed"])
