"""The online estimate of the deposition model (loop/adaptation.py): it converges on a biased plant, follows a
change, keeps what the speeds do not excite at the prior (no wind-up), and survives state / restore."""

import math

import numpy as np
import pytest

from waamopt.errors import InvalidInput
from waamopt.loop import AdaptationSettings, ModelEstimate
from waamopt.process import deposition_model

LENGTH = 0.065  # m, the paper's wall
CENTRES = (np.arange(40) + 0.5) * LENGTH / 40


def layer(rng, a, b, speed_mm_s, spread=0.03, noise=0.04):
    """Segment speeds (m/s) about `speed_mm_s` and the heights (m) a plant ln dh = a ln v + b lays, with
    correlated relative noise."""
    v = speed_mm_s * np.exp(rng.normal(0.0, spread, len(CENTRES)))
    wobble = np.convolve(rng.normal(0.0, 1.0, len(CENTRES) + 8), np.ones(9) / 3.0, mode="valid")
    dh = np.exp(b + a * np.log(v)) * (1.0 + noise * wobble)
    return v * 1e-3, dh * 1e-3


def test_the_estimate_converges_on_a_biased_plant_at_the_speeds_welded():
    prior = deposition_model("ER4043", 100)
    a, b = prior.a * 1.1, prior.b - 0.1  # about 20 % less height at 5 mm/s than the library says
    estimate = ModelEstimate(prior)
    rng = np.random.default_rng(0)
    for _ in range(12):
        assert estimate.update(*layer(rng, a, b, 5.0), CENTRES, LENGTH)
    true = math.exp(b + a * math.log(5.0))
    model = estimate.model
    assert model.height_mm(5.0) == pytest.approx(true, rel=0.02)  # the library model was 22 % off
    assert abs(prior.height_mm(5.0) / true - 1) > 0.2
    report = estimate.summary()
    assert report["layers"] == 12 and report["height_std_pct"] < 3.0 and report["height_mm"] == pytest.approx(true, rel=0.02)
    # one speed hardly identifies the slope: a stays within its prior's reach, its uncertainty bounded by it
    assert report["std_a"] <= AdaptationSettings().prior_std_a * 1.0001
    assert model.covariance_ab.shape == (2, 2) and model.a < 0


def test_speeds_that_vary_identify_the_slope_too():
    prior = deposition_model("ER4043", 100)
    a, b = prior.a * 0.9, prior.b + 0.1
    estimate = ModelEstimate(prior, AdaptationSettings(forgetting=0.95))
    rng = np.random.default_rng(1)
    for k in range(30):
        estimate.update(*layer(rng, a, b, (3.5, 5.0, 8.0)[k % 3]), CENTRES, LENGTH)
    assert estimate.model.a == pytest.approx(a, abs=0.03)
    assert estimate.model.b == pytest.approx(b, abs=0.06)


def test_forgetting_follows_a_process_that_changes_and_keeps_a_steady_one():
    prior = deposition_model("ER4043", 100)
    rng = np.random.default_rng(2)
    fast, slow = ModelEstimate(prior, AdaptationSettings(forgetting=0.6)), ModelEstimate(prior, AdaptationSettings(forgetting=1.0))
    for _ in range(15):
        data = layer(rng, prior.a, prior.b, 5.0)
        fast.update(*data, CENTRES, LENGTH)
        slow.update(*data, CENTRES, LENGTH)
    for _ in range(5):  # the wire changes: 15 % less height
        data = layer(rng, prior.a, prior.b + math.log(0.85), 5.0)
        fast.update(*data, CENTRES, LENGTH)
        slow.update(*data, CENTRES, LENGTH)
    now = 0.85 * prior.height_mm(5.0)
    assert fast.model.height_mm(5.0) == pytest.approx(now, rel=0.03)  # followed within 5 layers
    assert abs(slow.model.height_mm(5.0) / now - 1) > 0.03  # without forgetting, 15 old layers hold it back


def test_layers_without_usable_data_change_nothing_and_state_round_trips():
    prior = deposition_model("ER4043", 100)
    estimate = ModelEstimate(prior)
    v = np.full(len(CENTRES), 5e-3)
    assert not estimate.update(v, np.full(len(CENTRES), np.nan), CENTRES, LENGTH)  # no scan
    assert not estimate.update(v, np.zeros(len(CENTRES)), CENTRES, LENGTH)  # nothing deposited
    assert estimate.layers == 0 and estimate.model is prior
    rng = np.random.default_rng(3)
    for _ in range(3):
        estimate.update(*layer(rng, prior.a, prior.b - 0.1, 5.0), CENTRES, LENGTH)
    copy = ModelEstimate(prior)
    copy.restore(estimate.state())
    assert copy.summary() == estimate.summary()
    data = layer(rng, prior.a, prior.b - 0.1, 5.0)
    estimate.update(*data, CENTRES, LENGTH)
    copy.update(*data, CENTRES, LENGTH)
    np.testing.assert_array_equal(copy.theta, estimate.theta)
    with pytest.raises(InvalidInput, match="2 x 2"):
        copy.restore({"theta": [1.0], "covariance": [[1.0]], "layers": 1})
    with pytest.raises(InvalidInput, match="forgetting"):
        AdaptationSettings(forgetting=0.0)
    with pytest.raises(InvalidInput, match="observation_std"):
        AdaptationSettings(observation_std=float("nan"))
