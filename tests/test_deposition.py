"""Deposition model ln(dh_mm) = a ln(v_mm_s) + b: check values, inverse, ranges, library and material files."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from waamopt.errors import InvalidInput
from waamopt.process import (
    DepositionModel,
    MaterialFileError,
    deposition_model,
    get_material,
    list_materials,
    load_material,
    material_library,
)

# Feed rates (ipm) the reference data publishes, per material.
PUBLISHED_FEEDS = {
    "ER4043": list(range(100, 241, 10)),
    "ER70S-6": list(range(100, 251, 10)),
    "316L": list(range(100, 251, 10)),
}
PAPER_RMSE_MM = {100: 0.27, 110: 0.12, 130: 0.13, 150: 0.18, 170: 0.21, 240: 0.10}  # ER4043 only
ALL_MODELS = [(mat, feed) for mat, feeds in PUBLISHED_FEEDS.items() for feed in feeds]

GOOD_FILE = """\
material: ER5356
description: test wire
speed_range_mm_s: [3.0, 15.0]
feed_rates:
  - {feed_ipm: 150, a: -0.5, b: 1.5, rmse_mm: 0.2}
  - {feed_ipm: 175.5, a: -0.4, b: 1.2, speed_range_mm_s: [4, 12]}
"""


# --- check values (reference/process.md) -------------------------------------------------------------------


def test_check_value_er4043_100ipm_forward():
    assert deposition_model("ER4043", 100).height_mm(5.0) == pytest.approx(2.342, abs=5e-4)


def test_check_value_er4043_160ipm_inverse():
    assert deposition_model("ER4043", 160).speed_mm_s(1.8) == pytest.approx(9.91, abs=5e-3)


def test_check_value_er70s6_200ipm_forward():
    assert deposition_model("ER70S-6", 200).height_mm(7.0) == pytest.approx(1.352, abs=5e-4)


def test_forward_is_the_published_formula():
    m = deposition_model("316L", 170)
    v = np.array([2.0, 3.7, 11.0, 20.0])
    assert np.allclose(m.height_mm(v), np.exp(m.b) * v**m.a, rtol=1e-14)
    assert np.allclose(m.speed_mm_s(m.height_mm(v)), v, rtol=1e-12)
    assert (m.a, m.b) == (-0.31235952, 1.04687969)


# --- the bundled library ---------------------------------------------------------------------------------------


def test_library_has_every_published_feed_rate():
    listed = list_materials()
    assert set(listed) == set(PUBLISHED_FEEDS)
    for mat, feeds in PUBLISHED_FEEDS.items():
        assert listed[mat] == tuple(float(f) for f in feeds)


@pytest.mark.parametrize("mat, feed", ALL_MODELS)
def test_every_bundled_model_is_valid_on_2_to_20_mm_s(mat, feed):
    m = deposition_model(mat, feed)
    assert m.material == mat and m.feed_ipm == feed
    assert m.speed_range_mm_s == (2.0, 20.0)
    assert m.a < 0
    lo, hi = m.height_range_mm()
    assert 0 < lo < hi
    assert m.height_mm(20.0) == pytest.approx(lo) and m.height_mm(2.0) == pytest.approx(hi)
    assert m.source.endswith(f"{mat}.yaml")


def test_rmse_is_the_papers_where_given():
    for feed in PUBLISHED_FEEDS["ER4043"]:
        assert deposition_model("ER4043", feed).rmse_mm == PAPER_RMSE_MM.get(feed)
    assert all(deposition_model(m, f).rmse_mm is None for m, f in ALL_MODELS if m != "ER4043")


def test_130ipm_uses_the_b_from_the_data_not_the_misprint():
    assert deposition_model("ER4043", 130).b == pytest.approx(1.29815246)


def test_material_names_are_case_insensitive_and_feed_rates_accept_floats():
    assert deposition_model("er70s-6", 200.0).b == deposition_model("ER70S-6", 200).b
    assert get_material("316l").name == "316L"


def test_unknown_material_lists_the_known_ones():
    with pytest.raises(InvalidInput) as err:
        deposition_model("ER5356", 100)
    for name in ("ER5356", "ER4043", "ER70S-6", "316L"):
        assert name in str(err.value)


def test_unknown_feed_rate_lists_the_known_ones():
    with pytest.raises(InvalidInput) as err:
        deposition_model("ER4043", 105)
    msg = str(err.value)
    assert "105" in msg and "100" in msg and "240" in msg and "ER4043" in msg
    with pytest.raises(InvalidInput, match="250"):  # ER4043 stops at 240, the steels go to 250
        deposition_model("ER4043", 250)


# --- shapes, inverse, monotonicity ---------------------------------------------------------------------------------


def test_scalar_in_scalar_out_array_in_array_out():
    m = deposition_model("ER4043", 100)
    assert isinstance(m.height_mm(5), float) and isinstance(m.speed_mm_s(2.0), float)
    assert isinstance(m.height_mm(np.float64(5)), float)
    grid = np.array([[2.0, 5.0, 9.0], [12.0, 15.0, 20.0]])
    h = m.height_mm(grid)
    assert isinstance(h, np.ndarray) and h.shape == (2, 3)
    assert m.speed_mm_s(h).shape == (2, 3)
    assert m.height_mm([5.0]).shape == (1,)
    assert m.height_mm([5.0])[0] == m.height_mm(5.0)


def test_height_decreases_with_speed_and_slope_matches_finite_differences():
    m = deposition_model("ER70S-6", 200)
    v = np.linspace(2.0, 20.0, 200)
    assert np.all(np.diff(m.height_mm(v)) < 0)
    inner = v[1:-1]
    eps = 1e-6
    fd = (m.height_mm(inner + eps) - m.height_mm(inner - eps)) / (2 * eps)
    assert np.allclose(m.height_slope(inner), fd, rtol=1e-6)
    assert np.all(m.height_slope(v) < 0)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(ALL_MODELS), st.floats(2.0, 20.0))
def test_inverse_of_forward_is_identity(model, v):
    m = deposition_model(*model)
    assert m.speed_mm_s(m.height_mm(v)) == pytest.approx(v, rel=1e-10)


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(ALL_MODELS), st.floats(0.0, 1.0))
def test_forward_of_inverse_is_identity_on_the_height_range(model, t):
    m = deposition_model(*model)
    lo, hi = m.height_range_mm()
    dh = lo + t * (hi - lo)
    v = m.speed_mm_s(dh)
    assert 2.0 <= v <= 20.0
    assert m.height_mm(v) == pytest.approx(dh, rel=1e-10)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.5, -0.05), st.floats(-2.0, 3.0), st.floats(0.01, 1000.0))
def test_round_trip_with_extrapolation_for_any_decreasing_model(a, b, v):
    m = DepositionModel("X", 100, a, b, 2.0, 20.0)
    assert m.speed_mm_s(m.height_mm(v, extrapolate=True), extrapolate=True) == pytest.approx(v, rel=1e-9)


# --- ranges and bad input ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("v", [1.99, 0.5, 20.01, 50.0])
def test_speed_outside_the_identified_range_is_an_error_naming_value_and_range(v):
    m = deposition_model("ER4043", 100)
    with pytest.raises(InvalidInput) as err:
        m.height_mm(v)
    msg = str(err.value)
    assert f"{v:g}" in msg and "2..20 mm/s" in msg and "extrapolate=True" in msg
    with pytest.raises(InvalidInput):
        m.height_slope(v)


def test_an_array_with_one_speed_out_of_range_names_its_index():
    m = deposition_model("ER4043", 100)
    with pytest.raises(InvalidInput, match=r"25 mm/s \(at index 2\)"):
        m.height_mm([3.0, 4.0, 25.0, 5.0])


def test_height_outside_the_height_range_is_an_error():
    m = deposition_model("ER4043", 160)
    lo, hi = m.height_range_mm()
    for dh in (0.9 * lo, 1.1 * hi):
        with pytest.raises(InvalidInput) as err:
            m.speed_mm_s(dh)
        assert f"{dh:.6g}" in str(err.value) and f"{lo:.6g}..{hi:.6g} mm" in str(err.value)


def test_range_ends_are_inside_and_inverse_never_leaves_the_range():
    m = deposition_model("ER4043", 100)
    lo, hi = m.height_range_mm()
    assert m.speed_mm_s(lo) == pytest.approx(20.0, rel=1e-12) and m.speed_mm_s(lo) <= 20.0
    assert m.speed_mm_s(hi) == pytest.approx(2.0, rel=1e-12) and m.speed_mm_s(hi) >= 2.0
    assert m.height_mm([2.0, 20.0]).shape == (2,)


def test_extrapolation_on_request_follows_the_formula():
    m = deposition_model("ER4043", 100)
    assert m.height_mm(25.0, extrapolate=True) == pytest.approx(math.exp(m.b) * 25.0**m.a, rel=1e-14)
    assert m.height_mm(1.0, extrapolate=True) == pytest.approx(math.exp(m.b), rel=1e-14)
    dh = 10.0  # taller than any identified speed gives
    v = m.speed_mm_s(dh, extrapolate=True)
    assert v < 2.0 and m.height_mm(v, extrapolate=True) == pytest.approx(dh, rel=1e-12)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("extrapolate", [False, True])
def test_non_positive_or_non_finite_input_is_always_an_error(bad, extrapolate):
    m = deposition_model("ER70S-6", 200)
    for call in (m.height_mm, m.speed_mm_s, m.height_slope):
        with pytest.raises(InvalidInput, match="finite and > 0"):
            call(bad, extrapolate=extrapolate)
        with pytest.raises(InvalidInput, match="at index 1"):
            call([5.0, bad], extrapolate=extrapolate)


def test_non_numeric_input_is_an_error():
    with pytest.raises(InvalidInput, match="number"):
        deposition_model("ER4043", 100).height_mm("fast")


# --- the model value -----------------------------------------------------------------------------------------


def test_model_is_frozen_and_validates_itself():
    m = deposition_model("ER4043", 100)
    with pytest.raises(dataclasses.FrozenInstanceError):
        m.a = -0.5
    with pytest.raises(InvalidInput, match="a = 0.1 must be < 0"):
        DepositionModel("X", 100, 0.1, 1.0, 2.0, 20.0)
    with pytest.raises(InvalidInput, match="must be < 0"):
        DepositionModel("X", 100, 0.0, 1.0, 2.0, 20.0)
    with pytest.raises(InvalidInput, match="v_min < v_max"):
        DepositionModel("X", 100, -0.5, 1.0, 20.0, 2.0)
    with pytest.raises(InvalidInput, match="not finite"):
        DepositionModel("X", 100, -0.5, float("nan"), 2.0, 20.0)
    with pytest.raises(InvalidInput, match="positive semidefinite"):
        DepositionModel("X", 100, -0.5, 1.0, 2.0, 20.0, covariance_ab=[[-1.0, 0.0], [0.0, 1.0]])
    cov = DepositionModel("X", 100, -0.5, 1.0, 2.0, 20.0, covariance_ab=[[4e-4, -1e-4], [-1e-4, 9e-4]])
    assert cov.standard_errors == pytest.approx((0.02, 0.03))
    assert not cov.covariance_ab.flags.writeable


# --- user material files -------------------------------------------------------------------------------------------------


def test_a_user_file_adds_a_new_material(tmp_path):
    (tmp_path / "ER5356.yaml").write_text(GOOD_FILE)
    m = deposition_model("ER5356", 150, library=[tmp_path])
    assert (m.a, m.b, m.rmse_mm, m.speed_range_mm_s) == (-0.5, 1.5, 0.2, (3.0, 15.0))
    assert m.height_mm(4.0) == pytest.approx(math.exp(1.5) * 4.0**-0.5)
    odd = deposition_model("ER5356", 175.5, library=tmp_path / "ER5356.yaml")  # a file works as well as a directory
    assert odd.speed_range_mm_s == (4.0, 12.0)
    with pytest.raises(InvalidInput, match="outside the identified range 4..12"):
        odd.height_mm(3.5)
    listed = list_materials(library=[tmp_path])
    assert listed["ER5356"] == (150.0, 175.5) and "ER4043" in listed  # extends, does not replace
    with pytest.raises(InvalidInput, match="unknown material 'ER5356'"):
        deposition_model("ER5356", 150)  # not in the bundled library


def test_a_user_file_overrides_one_bundled_feed_rate_and_keeps_the_others(tmp_path):
    (tmp_path / "my_4043.yaml").write_text(
        "material: ER4043\nspeed_range_mm_s: [4, 16]\nfeed_rates:\n  - {feed_ipm: 100, a: -0.6, b: 1.8}\n"
        "  - {feed_ipm: 105, a: -0.6, b: 1.81}\n"
    )
    mine = deposition_model("ER4043", 100, library=[tmp_path])
    assert (mine.a, mine.b, mine.speed_range_mm_s) == (-0.6, 1.8, (4.0, 16.0))
    assert deposition_model("ER4043", 105, library=[tmp_path]).b == 1.81
    assert deposition_model("ER4043", 160, library=[tmp_path]).b == 1.647  # bundled entry still there
    assert deposition_model("ER4043", 100).b == 1.84913  # the bundled library itself is untouched
    mat = material_library([tmp_path])["ER4043"]
    assert len(mat.feed_rates_ipm) == 16 and list(mat.feed_rates_ipm) == sorted(mat.feed_rates_ipm)


def test_earlier_user_paths_win(tmp_path):
    first, second = tmp_path / "first", tmp_path / "second"
    first.mkdir(), second.mkdir()
    (first / "w.yaml").write_text("material: W1\nspeed_range_mm_s: [2, 20]\nfeed_rates: [{feed_ipm: 100, a: -0.5, b: 1.0}]\n")
    (second / "w.yaml").write_text("material: W1\nspeed_range_mm_s: [2, 20]\nfeed_rates: [{feed_ipm: 100, a: -0.5, b: 2.0}]\n")
    assert deposition_model("W1", 100, library=[first, second]).b == 1.0
    assert deposition_model("W1", 100, library=[second, first]).b == 2.0


def test_a_missing_library_path_is_an_error(tmp_path):
    with pytest.raises(InvalidInput, match="nowhere"):
        deposition_model("ER4043", 100, library=[tmp_path / "nowhere"])


# --- malformed material files: the error names the file and the key ------------------------------------------------------

HEAD = "material: X1\nspeed_range_mm_s: [2, 20]\nfeed_rates:\n"
MALFORMED = {
    "missing_b": (HEAD + "  - {feed_ipm: 100, a: -0.5}\n", "feed_rates[0].b", "required"),
    "increasing": (HEAD + "  - {feed_ipm: 100, a: -0.5, b: 1}\n  - {feed_ipm: 110, a: 0.3, b: 1}\n", "feed_rates[1].a", "< 0"),
    "flat": (HEAD + "  - {feed_ipm: 100, a: 0.0, b: 1}\n", "feed_rates[0].a", "< 0"),
    "nan_a": (HEAD + "  - {feed_ipm: 100, a: .nan, b: 1}\n", "feed_rates[0].a", "finite"),
    "typo": (HEAD + "  - {feed_ipm: 100, a: -0.5, b: 1, rmse: 0.1}\n", "feed_rates[0].rmse", "unknown key 'rmse'"),
    "duplicate": (HEAD + "  - {feed_ipm: 100, a: -0.5, b: 1}\n  - {feed_ipm: 100.0, a: -0.4, b: 1}\n", "feed_rates[1].feed_ipm", "twice"),
    "no_range": ("material: X1\nfeed_rates:\n  - {feed_ipm: 100, a: -0.5, b: 1}\n", "feed_rates[0].speed_range_mm_s", "speed range"),
    "reversed_range": ("material: X1\nspeed_range_mm_s: [20, 2]\nfeed_rates:\n  - {feed_ipm: 100, a: -0.5, b: 1}\n", "speed_range_mm_s", "v_min < v_max"),
    "negative_feed": (HEAD + "  - {feed_ipm: -100, a: -0.5, b: 1}\n", "feed_rates[0].feed_ipm", "greater than 0"),
    "no_material": ("speed_range_mm_s: [2, 20]\nfeed_rates:\n  - {feed_ipm: 100, a: -0.5, b: 1}\n", "material", "required"),
    "no_entries": ("material: X1\nspeed_range_mm_s: [2, 20]\nfeed_rates: []\n", "feed_rates", "at least 1"),
    "asymmetric_cov": (HEAD + "  - {feed_ipm: 100, a: -0.5, b: 1, covariance_ab: [[1, 2], [3, 1]]}\n", "feed_rates[0].covariance_ab", "symmetric"),
    "not_a_mapping": ("- 1\n- 2\n", "<top level>", "mapping"),
    "bad_yaml": ("material: X1\nfeed_rates: [\n  - {feed_ipm: 100\n", "line 3", "not valid YAML"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_a_malformed_material_file_names_file_and_key(tmp_path, case):
    text, key, problem = MALFORMED[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(text)
    with pytest.raises(MaterialFileError) as err:
        load_material(path)
    assert isinstance(err.value, InvalidInput)
    assert err.value.path == str(path)
    assert err.value.key.startswith(key)
    msg = str(err.value)
    assert str(path) in msg and key in msg and problem in msg
    with pytest.raises(MaterialFileError, match=case):  # in a library directory it is not skipped silently
        deposition_model("ER4043", 100, library=[tmp_path])


def test_an_unreadable_material_file_is_an_error(tmp_path):
    with pytest.raises(MaterialFileError, match="cannot read"):
        load_material(tmp_path / "absent.yaml")
