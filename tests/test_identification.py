"""Identification: the log-log least-squares fit, its uncertainty, saving into material files, the schedule."""

import os
import shutil

import numpy as np
import pytest
import yaml
from scipy import stats

from waamopt.errors import InvalidInput
from waamopt.process import (
    DepositionModel,
    MaterialFileError,
    deposition_model,
    fit_deposition_model,
    fit_from_schedule,
    identification_schedule,
    load_material,
    save_model,
)
from waamopt.process.deposition import BUNDLED_DIR

PAPER_SPEEDS = np.repeat(np.arange(20.0, 1.0, -2.0), 2)  # 20, 20, 18, 18, ..., 2, 2 mm/s


def heights(a, b, v):
    return np.exp(b) * np.asarray(v) ** a


# --- the fit ----------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("a, b", [(-0.62015, 1.84913), (-0.33326134, 0.95033665), (-1.2, -0.5), (-0.05, 2.5)])
def test_noiseless_data_gives_the_coefficients_exactly(a, b):
    m = fit_deposition_model(PAPER_SPEEDS, heights(a, b, PAPER_SPEEDS), material="ER4043", feed_ipm=130)
    assert m.a == pytest.approx(a, abs=1e-12) and m.b == pytest.approx(b, abs=1e-12)
    assert m.rmse_mm == pytest.approx(0.0, abs=1e-12)
    assert np.allclose(m.covariance_ab, 0.0, atol=1e-24)
    assert (m.material, m.feed_ipm, m.n_points) == ("ER4043", 130.0, 20)
    assert m.speed_range_mm_s == (2.0, 20.0)


def test_speed_range_is_the_datas_range():
    v = np.array([3.5, 7.0, 4.0, 11.25, 9.0])
    m = fit_deposition_model(v, heights(-0.5, 1.5, v), material="X", feed_ipm=100)
    assert m.speed_range_mm_s == (3.5, 11.25)
    with pytest.raises(InvalidInput, match="3.5..11.25"):
        m.height_mm(3.0)


def test_estimates_and_standard_errors_match_an_independent_regression():
    rng = np.random.default_rng(7)
    v = rng.uniform(2.0, 20.0, 30)
    dh = heights(-0.45, 1.4, v) * np.exp(rng.normal(0.0, 0.08, v.shape))
    m = fit_deposition_model(v, dh, material="X", feed_ipm=150)
    ref = stats.linregress(np.log(v), np.log(dh))
    assert m.a == pytest.approx(ref.slope, rel=1e-12) and m.b == pytest.approx(ref.intercept, rel=1e-12)
    se_a, se_b = m.standard_errors
    assert se_a == pytest.approx(ref.stderr, rel=1e-10)
    assert se_b == pytest.approx(ref.intercept_stderr, rel=1e-10)
    # the a-b covariance, from the textbook formula cov = s^2 (X^T X)^-1 written out independently
    X = np.column_stack([np.log(v), np.ones_like(v)])
    r = np.log(dh) - X @ np.array([m.a, m.b])
    assert np.allclose(m.covariance_ab, (r @ r) / (len(v) - 2) * np.linalg.inv(X.T @ X), rtol=1e-9)
    # RMSE in height space (mm), not log space
    assert m.rmse_mm == pytest.approx(np.sqrt(np.mean((dh - np.exp(m.b) * v**m.a) ** 2)), rel=1e-12)
    assert m.rmse_mm != pytest.approx(np.sqrt(np.mean(r**2)), rel=1e-3)


def test_stated_uncertainty_covers_the_true_value_over_many_seeds():
    """A real calibration check: over 300 noisy identification prints (the paper's schedule, log-normal
    height noise), the true (a, b) lies within 3 standard errors in nearly every seed, within 1 standard
    error in about 67 % of seeds (t distribution, 18 dof), and the stated standard error matches the
    scatter of the estimates across seeds. Overstated or understated uncertainty fails."""
    a_true, b_true, sigma = -0.62015, 1.84913, 0.06
    z_a, z_b, a_hat, se_a = [], [], [], []
    for seed in range(300):
        rng = np.random.default_rng(1000 + seed)
        dh = heights(a_true, b_true, PAPER_SPEEDS) * np.exp(rng.normal(0.0, sigma, PAPER_SPEEDS.shape))
        m = fit_deposition_model(PAPER_SPEEDS, dh, material="ER4043", feed_ipm=100)
        sa, sb = m.standard_errors
        z_a.append((m.a - a_true) / sa)
        z_b.append((m.b - b_true) / sb)
        a_hat.append(m.a)
        se_a.append(sa)
    z_a, z_b = np.abs(z_a), np.abs(z_b)
    for z in (z_a, z_b):
        assert np.mean(z < 3.0) >= 0.97
        assert 0.58 <= np.mean(z < 1.0) <= 0.76
    assert np.std(a_hat) / np.mean(se_a) == pytest.approx(1.0, abs=0.15)
    assert abs(np.mean(a_hat) - a_true) < 3 * np.std(a_hat) / np.sqrt(len(a_hat))  # unbiased


def test_height_noise_of_the_papers_size_recovers_the_model_within_its_error():
    """Additive height noise (the paper's ~0.1-0.3 mm RMSE) over several seeds: the fit is usable."""
    truth = deposition_model("ER4043", 100)
    inside = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        dh = truth.height_mm(PAPER_SPEEDS) + rng.normal(0.0, 0.1, PAPER_SPEEDS.shape)
        m = fit_deposition_model(PAPER_SPEEDS, dh, material="ER4043", feed_ipm=100)
        se_a, se_b = m.standard_errors
        inside += abs(m.a - truth.a) < 3 * se_a and abs(m.b - truth.b) < 3 * se_b
        assert 0.05 < m.rmse_mm < 0.2
    assert inside >= 17


@pytest.mark.parametrize(
    "v, dh, match",
    [
        ([5.0, 5.0, 5.0, 5.0], [2.3, 2.4, 2.2, 2.35], "same speed"),
        ([4.0, 6.0], [2.5, 2.0], "at least 3"),
        ([], [], "at least 3"),
        ([4.0, 6.0, 8.0], [2.5, 2.0], "3 speeds but 2 heights"),
        ([4.0, 6.0, 8.0], [2.5, 0.0, 1.8], r"heights_mm\[1\]"),
        ([4.0, 6.0, 8.0], [2.5, -2.0, 1.8], r"heights_mm\[1\]"),
        ([4.0, -6.0, 8.0], [2.5, 2.0, 1.8], r"speeds_mm_s\[1\]"),
        ([4.0, 0.0, 8.0], [2.5, 2.0, 1.8], r"speeds_mm_s\[1\]"),
        ([4.0, 6.0, np.nan], [2.5, 2.0, 1.8], r"speeds_mm_s\[2\]"),
        ([4.0, 6.0, 8.0], [np.nan, 2.0, 1.8], r"heights_mm\[0\]"),
        ([4.0, 6.0, 8.0], [2.5, np.inf, 1.8], r"heights_mm\[1\]"),
        ([[4.0, 6.0, 8.0]], [[2.5, 2.0, 1.8]], "1-D"),
        ([4.0, 6.0, 8.0], [1.5, 2.0, 2.5], "not negative"),
        ([4.0, 6.0, 8.0], [2.0, 2.0, 2.0], "not negative"),
    ],
)
def test_degenerate_data_is_a_clear_error(v, dh, match):
    with pytest.raises(InvalidInput, match=match):
        fit_deposition_model(v, dh, material="X", feed_ipm=100)


def test_three_points_at_two_speeds_is_enough():
    m = fit_deposition_model([4.0, 4.0, 8.0], [2.5, 2.7, 1.9], material="X", feed_ipm=100)
    assert m.a < 0 and m.n_points == 3 and m.standard_errors[0] > 0


# --- saving into material files ---------------------------------------------------------------------------------


def _fitted(material="ER4043", feed=125, seed=3):
    rng = np.random.default_rng(seed)
    dh = heights(-0.5, 1.6, PAPER_SPEEDS) * np.exp(rng.normal(0.0, 0.05, PAPER_SPEEDS.shape))
    return fit_deposition_model(PAPER_SPEEDS, dh, material=material, feed_ipm=feed)


def _same(m1: DepositionModel, m2: DepositionModel):
    assert (m1.material, m1.feed_ipm, m1.a, m1.b) == (m2.material, m2.feed_ipm, m2.a, m2.b)
    assert (m1.speed_range_mm_s, m1.rmse_mm, m1.n_points) == (m2.speed_range_mm_s, m2.rmse_mm, m2.n_points)
    assert np.array_equal(m1.covariance_ab, m2.covariance_ab)


def test_save_to_a_new_file_and_load_back_exactly(tmp_path):
    model = _fitted("ER5356", 150)
    path = save_model(model, tmp_path / "ER5356.yaml")
    loaded = load_material(path)
    assert loaded.name == "ER5356" and loaded.feed_rates_ipm == (150.0,)
    _same(loaded.model(150), model)
    raw = yaml.safe_load(path.read_text())
    assert set(raw["feed_rates"][0]) == {"feed_ipm", "a", "b", "speed_range_mm_s", "rmse_mm", "covariance_ab", "n_points"}
    _same(deposition_model("ER5356", 150, library=[tmp_path]), model)  # and the library finds it


def test_save_adds_or_replaces_one_feed_rate_and_keeps_the_rest(tmp_path):
    path = tmp_path / "ER4043.yaml"
    shutil.copy(BUNDLED_DIR / "ER4043.yaml", path)
    before = load_material(path)

    new = _fitted("ER4043", 125)
    save_model(new, path)
    after = load_material(path)
    assert after.feed_rates_ipm == tuple(sorted(before.feed_rates_ipm + (125.0,)))
    _same(after.model(125), new)
    for feed in before.feed_rates_ipm:
        _same(after.model(feed), before.model(feed))

    replacement = _fitted("ER4043", 100, seed=4)
    save_model(replacement, path)
    again = load_material(path)
    assert again.feed_rates_ipm == after.feed_rates_ipm
    _same(again.model(100), replacement)
    _same(again.model(160), before.model(160))
    raw = yaml.safe_load(path.read_text())
    assert raw["source"] == yaml.safe_load((BUNDLED_DIR / "ER4043.yaml").read_text())["source"]


def test_save_refuses_a_file_of_another_material_and_a_malformed_file(tmp_path):
    steel = tmp_path / "steel.yaml"
    shutil.copy(BUNDLED_DIR / "ER70S-6.yaml", steel)
    broken = tmp_path / "broken.yaml"
    broken.write_text("material: ER4043\nfeed_rates: [{feed_ipm: 100, a: 0.5, b: 1}]\n")
    for path, match in ((steel, "ER70S-6"), (broken, r"feed_rates\[0\].a")):
        original = path.read_bytes()
        with pytest.raises(MaterialFileError, match=match):
            save_model(_fitted("ER4043"), path)
        assert path.read_bytes() == original


@pytest.mark.parametrize("failing", ["fsync", "replace"])
def test_a_failing_write_leaves_the_old_file_intact(tmp_path, monkeypatch, failing):
    path = tmp_path / "ER4043.yaml"
    shutil.copy(BUNDLED_DIR / "ER4043.yaml", path)
    original = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, failing, boom)
    with pytest.raises(OSError, match="No space"):
        save_model(_fitted("ER4043", 125), path)
    monkeypatch.undo()
    assert path.read_bytes() == original
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ER4043.yaml"]  # no temporary file left behind
    assert 125.0 not in load_material(path).feed_rates_ipm


def test_save_keeps_the_files_permissions(tmp_path):
    path = tmp_path / "ER4043.yaml"
    shutil.copy(BUNDLED_DIR / "ER4043.yaml", path)
    os.chmod(path, 0o640)
    save_model(_fitted("ER4043", 125), path)
    assert path.stat().st_mode & 0o777 == 0o640


# --- the identification schedule -------------------------------------------------------------------------------------


def test_the_papers_schedule():
    s = identification_schedule()
    assert s.n_layers == 22 and s.n_base_layers == 2
    assert list(s.base) == [True, True] + [False] * 20
    assert np.array_equal(s.measured_speeds_mm_s, PAPER_SPEEDS)
    assert s.measured_speeds_mm_s[0] == 20.0 and s.measured_speeds_mm_s[-1] == 2.0
    assert np.all(s.speeds_mm_s[:2] == 5.0)
    assert not s.speeds_mm_s.flags.writeable


def test_schedule_parameters():
    s = identification_schedule(base_layers=0, start=4, stop=10, step=3, layers_per_speed=3, base_speed_mm_s=6)
    assert list(s.speeds_mm_s) == [4, 4, 4, 7, 7, 7, 10, 10, 10] and not s.base.any()
    s = identification_schedule(base_layers=3, start=12, stop=3, step=4.5, layers_per_speed=1, base_speed_mm_s=8)
    assert list(s.speeds_mm_s) == [8, 8, 8, 12, 7.5, 3] and list(s.base) == [True] * 3 + [False] * 3
    fine = identification_schedule(start=20, stop=2, step=0.1, layers_per_speed=1)
    assert len(fine.measured_speeds_mm_s) == 181 and fine.measured_speeds_mm_s[-1] == 2.0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"step": 4}, "does not divide"),
        ({"start": 5, "stop": 5}, "one speed"),
        ({"step": 0}, "step"),
        ({"stop": -2}, "stop"),
        ({"start": float("nan")}, "start"),
        ({"layers_per_speed": 0}, "layers_per_speed"),
        ({"base_layers": -1}, "base_layers"),
        ({"base_layers": 1.5}, "base_layers"),
        ({"base_speed_mm_s": 0}, "base_speed_mm_s"),
    ],
)
def test_bad_schedule_parameters(kwargs, match):
    with pytest.raises(InvalidInput, match=match):
        identification_schedule(**kwargs)


def test_fit_from_a_printed_schedule_ignores_the_base_layers():
    truth = deposition_model("ER70S-6", 200)
    s = identification_schedule()
    layer_heights = np.where(s.base, 7.5, truth.height_mm(s.speeds_mm_s))  # base layers: anything
    m = fit_from_schedule(s, layer_heights, material="ER70S-6", feed_ipm=200)
    assert m.a == pytest.approx(truth.a, abs=1e-12) and m.b == pytest.approx(truth.b, abs=1e-12)
    assert m.speed_range_mm_s == (2.0, 20.0) and m.n_points == 20
    with pytest.raises(InvalidInput, match="one height per layer"):
        fit_from_schedule(s, layer_heights[2:], material="ER70S-6", feed_ipm=200)
