"""Parameters: Table 1 values, the vector layout, validation and the TOML round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from biped_codegen import Params, ParamsError, default_limits, default_params
from biped_codegen.params import N_PARAMS, PARAM_LAYOUT

LINK_KEYS = ("length", "mass", "inertia", "com_distance")


def _with(key, index, value):
    values = list(getattr(default_params(), key))
    values[index] = value
    return {key: tuple(values)}


def _toml_text(d):
    lines = ["[params]"]
    for key, value in d.items():
        if isinstance(value, list | tuple):
            value = "[" + ", ".join(_toml_number(v) for v in value) + "]"
        else:
            value = _toml_number(value)
        lines.append(f"{key} = {value}")
    return "\n".join(lines) + "\n"


def _toml_number(v):
    if isinstance(v, float) and math.isnan(v):
        return "nan"
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return repr(v)


def test_table1_defaults():
    p = default_params()
    assert p.length == (0.41, 0.41, 0.5, 0.41, 0.41)
    assert p.mass == (5.93, 10.9, 48.0, 10.9, 5.93)
    assert p.inertia == (0.69, 1.31, 18.99, 1.31, 0.69)
    assert p.com_distance == (0.258, 0.258, 0.391, 0.258, 0.258)
    assert p.gravity == 9.81
    assert p.total_mass == pytest.approx(81.66)


def test_vector_layout():
    p = default_params()
    v = p.vector()
    assert v.shape == (N_PARAMS,) == (21,)
    assert len(PARAM_LAYOUT) == N_PARAMS
    named = dict(zip(PARAM_LAYOUT, v, strict=True))
    for i in range(5):
        assert named[f"l{i + 1}"] == p.length[i]
        assert named[f"m{i + 1}"] == p.mass[i]
        assert named[f"I{i + 1}"] == p.inertia[i]
        assert named[f"d{i + 1}"] == p.com_distance[i]
    assert named["g"] == p.gravity
    assert Params.from_vector(v) == p
    with pytest.raises(ParamsError, match="p"):
        Params.from_vector(v[:20])


def test_perturbed_scales_mass_inertia_com_only():
    p = default_params()
    q = p.perturbed(1.5, 1.5, 1.5)
    assert q.length == p.length and q.gravity == p.gravity
    np.testing.assert_allclose(q.mass, np.array(p.mass) * 1.5)
    np.testing.assert_allclose(q.inertia, np.array(p.inertia) * 1.5)
    np.testing.assert_allclose(q.com_distance, np.array(p.com_distance) * 1.5)
    assert q.com_distance[2] == pytest.approx(0.5865)  # beyond the torso's length: allowed
    assert p.mass == (5.93, 10.9, 48.0, 10.9, 5.93)  # frozen: the original is unchanged
    with pytest.raises(ParamsError, match="com_distance"):
        p.perturbed(com_scale=3.0)  # torso CoM 1.17 m > 2 * 0.5 m


def test_accepts_displaced_torso_com():
    p = Params(**_with("com_distance", 2, 1.5 * 0.391))
    assert p.com_distance[2] == pytest.approx(0.5865)
    Params(**_with("com_distance", 2, 1.0))  # exactly 2 l is still allowed
    Params(**_with("com_distance", 0, 0.0))  # so is a CoM at the joint


@pytest.mark.parametrize("key", ["length", "mass", "inertia"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_rejects_nonpositive(key, value):
    with pytest.raises(ParamsError, match=rf"params\.{key}\[3\]"):
        Params(**_with(key, 3, value))


@pytest.mark.parametrize("key", LINK_KEYS)
@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_rejects_nonfinite(key, value):
    with pytest.raises(ParamsError, match=rf"params\.{key}\[1\]"):
        Params(**_with(key, 1, value))


@pytest.mark.parametrize("key", ["gravity", "toe", "heel"])
@pytest.mark.parametrize("value", [math.nan, math.inf, -9.81, "9.81", True])
def test_rejects_bad_scalar(key, value):
    with pytest.raises(ParamsError, match=rf"params\.{key}"):
        Params(**{key: value})


def test_the_foot_extents_from_the_ankle():
    """heel 0 (the ankle at the sole's back) is allowed, toe 0 is not; foot_length is gone."""
    assert Params(heel=0.0).heel == 0.0
    assert (default_params().heel, default_params().toe) == (0.05, 0.2)
    for key in ("gravity", "toe"):
        with pytest.raises(ParamsError, match=rf"params\.{key}: must be > 0"):
            Params(**{key: 0.0})
    with pytest.raises(ParamsError, match=r"params\.foot_length: replaced by params\.toe"):
        Params.from_dict({"foot_length": 0.2}, partial=True)


def test_rejects_com_beyond_twice_length():
    with pytest.raises(ParamsError, match=r"params\.com_distance\[2\]"):
        Params(**_with("com_distance", 2, 1.0001))
    with pytest.raises(ParamsError, match=r"params\.com_distance\[4\]"):
        Params(**_with("com_distance", 4, 0.83))
    with pytest.raises(ParamsError, match=r"params\.com_distance\[0\]"):
        Params(**_with("com_distance", 0, -0.01))


@pytest.mark.parametrize("key", LINK_KEYS)
def test_rejects_wrong_count_and_type(key):
    with pytest.raises(ParamsError, match=key):
        Params(**{key: (1.0, 1.0, 1.0, 1.0)})
    with pytest.raises(ParamsError, match=key):
        Params(**{key: "1 1 1 1 1"})
    with pytest.raises(ParamsError, match=key):
        Params(**{key: (1.0, 1.0, "x", 1.0, 1.0)})
    with pytest.raises(ParamsError, match=key):
        Params(**{key: 1.0})


def test_params_error_is_value_error():
    assert issubclass(ParamsError, ValueError)


# -- TOML ----------------------------------------------------------------------------------------
def test_toml_round_trip(tmp_path):
    for p in (default_params(), default_params().perturbed(1.5, 1.5, 1.5),
              Params(length=(0.1 + 0.2, 0.41, 0.5, 1 / 3, 0.41), gravity=9.80665,
                     heel=0.05, toe=0.25)):
        path = tmp_path / "params.toml"
        p.save(path)
        q = Params.load(path)
        assert q == p
        np.testing.assert_array_equal(q.vector(), p.vector())


def test_toml_integers_accepted(tmp_path):
    d = default_params().to_dict()
    d["mass"] = [6, 11, 48, 11, 6]
    path = tmp_path / "p.toml"
    path.write_text(_toml_text(d))
    assert Params.load(path).mass == (6.0, 11.0, 48.0, 11.0, 6.0)


@pytest.mark.parametrize("key", LINK_KEYS)
def test_toml_missing_key(tmp_path, key):
    d = default_params().to_dict()
    del d[key]
    path = tmp_path / "p.toml"
    path.write_text(_toml_text(d))
    with pytest.raises(ParamsError, match=rf"params\.{key}: missing key") as info:
        Params.load(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("key", "index", "value"),
    [
        ("mass", 2, -48.0),
        ("mass", 0, 0.0),
        ("length", 4, 0.0),
        ("inertia", 1, -1.31),
        ("mass", 3, math.nan),
        ("length", 0, math.inf),
        ("com_distance", 2, 1.2),
    ],
)
def test_toml_bad_values(tmp_path, key, index, value):
    d = default_params().to_dict()
    d[key][index] = value
    path = tmp_path / "p.toml"
    path.write_text(_toml_text(d))
    with pytest.raises(ParamsError, match=rf"params\.{key}\[{index}\]"):
        Params.load(path)


def test_toml_nan_gravity(tmp_path):
    d = default_params().to_dict()
    d["gravity"] = math.nan
    path = tmp_path / "p.toml"
    path.write_text(_toml_text(d))
    with pytest.raises(ParamsError, match="gravity"):
        Params.load(path)


def test_toml_structure_errors(tmp_path):
    path = tmp_path / "p.toml"
    path.write_text("[other]\nx = 1\n")
    with pytest.raises(ParamsError, match=r"\[params\]"):
        Params.load(path)
    d = default_params().to_dict()
    d["masses"] = d["mass"]
    path.write_text(_toml_text(d))
    with pytest.raises(ParamsError, match="masses"):
        Params.load(path)
    path.write_text("[params\nmass = \n")
    with pytest.raises(ParamsError, match="TOML"):
        Params.load(path)
    with pytest.raises(ParamsError, match="no such"):
        Params.load(tmp_path / "absent.toml")


def test_from_dict_partial():
    p = Params.from_dict({"mass": [1, 2, 3, 4, 5]}, partial=True)
    assert p.mass == (1.0, 2.0, 3.0, 4.0, 5.0) and p.length == default_params().length
    with pytest.raises(ParamsError, match="missing"):
        Params.from_dict({"mass": [1, 2, 3, 4, 5]})


def test_limits_table2():
    lim = default_limits()
    assert lim.q2 == pytest.approx((math.radians(190), math.radians(270)))
    assert lim.hip_height == (0.68, 0.72) and lim.torque == (-300.0, 300.0)
