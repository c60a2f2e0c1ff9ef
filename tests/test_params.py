"""VehicleParams: the preset, strict TOML reading, validation messages, exact round trips."""

from __future__ import annotations

import math

import pytest
import tomli_w

import tiltquad as tq
from tiltquad.params import PARAM_UNITS

P = tq.VehicleParams.default()
KEYS = ["m", "g", "l", "kp", "b", "Jxx", "Jyy", "Jzz", "JM", "JM_t", "kdx", "kdy", "kdz",
        "omega_max", "alpha_max", "tilt_rate_max", "tau_up", "tau_down"]


def write(tmp_path, data: dict, name="v.toml"):
    path = tmp_path / name
    path.write_text(tomli_w.dumps(data))
    return path


def test_default_preset_values():
    """DESIGN.md §2, and the hover speed sqrt(m g / 4 kp) ≈ 442 rad/s."""
    assert list(P.to_dict()) == KEYS
    assert (P.m, P.l, P.Jxx, P.Jyy, P.Jzz) == (0.68, 0.17, 0.007, 0.007, 0.012)
    assert (P.kp, P.JM, P.kdx, P.g, P.omega_max) == (8.54858e-6, 3.357e-5, 0.25, 9.81, 838.0)
    assert P.b == pytest.approx(0.016 * P.kp, rel=1e-12)
    assert P.alpha_max == math.pi / 2
    assert P.hover_speed == pytest.approx(441.684, abs=1e-3)
    assert set(PARAM_UNITS) == set(KEYS)


def test_save_load_round_trip_is_exact(tmp_path):
    Q = P.replace(m=0.1 + 0.2, kdx=1 / 3)
    path = Q.save(tmp_path / "sub" / "q.toml")
    R = tq.load_params(path)
    assert R == Q and R.to_dict() == Q.to_dict()
    assert tq.VehicleParams.from_dict(Q.to_dict()) == Q
    assert not list((tmp_path / "sub").glob("*.tmp"))


def test_frozen():
    with pytest.raises(Exception):
        P.m = 1.0  # type: ignore[misc]


BAD = [
    ({"mass": 1.0}, "unknown key 'mass'"),
    ({"m": "heavy"}, "key 'm' = 'heavy'"),
    ({"m": True}, "key 'm' = True"),
    ({"m": float("nan")}, "key 'm' = nan"),
    ({"kp": float("inf")}, "key 'kp' = inf"),
    ({"m": 0.0}, "key 'm' = 0.0: must be > 0"),
    ({"l": -0.1}, "key 'l' = -0.1"),
    ({"kp": 0.0}, "key 'kp' = 0.0"),
    ({"Jxx": -1.0}, "key 'Jxx' = -1.0"),
    ({"b": -1e-9}, "key 'b' = -1e-09: must be >= 0"),
    ({"JM": -1.0}, "key 'JM' = -1.0"),
    ({"kdy": -0.1}, "key 'kdy' = -0.1"),
    ({"g": -9.81}, "key 'g' = -9.81"),
    ({"Jzz": 0.02}, "key 'Jzz' = 0.02: violates the inertia triangle inequality Jxx + Jyy >= Jzz"),
    ({"Jxx": 0.03}, "key 'Jxx' = 0.03: violates the inertia triangle inequality Jyy + Jzz >= Jxx"),
    ({"omega_max": 0.0}, "key 'omega_max' = 0.0"),
    ({"alpha_max": 0.0}, "key 'alpha_max' = 0.0: must be in (0, pi]"),
    ({"alpha_max": 3.5}, "key 'alpha_max' = 3.5: must be in (0, pi]"),
]


@pytest.mark.parametrize("change, message", BAD)
def test_bad_files_name_file_key_and_value(tmp_path, change, message):
    data = P.to_dict()
    data.update(change)
    path = write(tmp_path, data)
    with pytest.raises(tq.ParamsError) as err:
        tq.load_params(path)
    text = str(err.value)
    assert str(path) in text and message in text
    assert "\n" not in text


def test_missing_key_and_bad_toml(tmp_path):
    data = P.to_dict()
    del data["JM"]
    with pytest.raises(tq.ParamsError, match=r"missing key 'JM'"):
        tq.load_params(write(tmp_path, data))
    bad = tmp_path / "broken.toml"
    bad.write_text("m = = 1\n")
    with pytest.raises(tq.ParamsError, match=r"broken.toml: not valid TOML"):
        tq.load_params(bad)
    with pytest.raises(tq.ParamsError, match=r"nope.toml: cannot read"):
        tq.load_params(tmp_path / "nope.toml")


def test_alpha_max_pi_and_zero_coefficients_are_valid():
    Q = P.replace(alpha_max=math.pi, b=0.0, JM=0.0, kdx=0.0, kdy=0.0, kdz=0.0, g=0.0)
    assert Q.thrust_to_weight == math.inf
