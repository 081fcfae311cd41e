"""Controller settings in groups: types, ranges, dotted-key errors, TOML tables, presets."""

from __future__ import annotations

import math
from dataclasses import fields

import pytest

from biped_codegen.control.config import (
    FLAT_KEYS,
    GROUPS,
    ConfigError,
    ControllerConfig,
    Departures,
    Paper,
    Solver,
    describe,
)
from biped_codegen.scenarios import ScenarioError, get_scenario


def test_every_field_declares_its_type_and_a_description():
    rows = describe()
    assert len(rows) == sum(len(fields(cls)) for cls in GROUPS.values())
    for key, hint, _default, _doc in rows:
        assert key.startswith("controller.") and key.count(".") == 2
        assert hint and hint != "typing.Any", key
    # numbers carry ranges: every float/int field of a group has lo or hi set
    for cls in GROUPS.values():
        for f in fields(cls):
            if f.type in ("float", "int"):
                assert f.metadata["lo"] is not None or f.metadata["hi"] is not None, f.name


@pytest.mark.parametrize(("group", "key", "bad", "match"), [
    (Paper, "horizon", 0, r"controller\.paper\.horizon: must be >= 1"),
    (Paper, "horizon", 2.0, r"controller\.paper\.horizon: expected an integer"),
    (Paper, "sigma", 0.0, r"controller\.paper\.sigma: must be > 0"),
    (Paper, "speed", "fast", r"controller\.paper\.speed: expected a number"),
    (Paper, "speed", math.nan, r"controller\.paper\.speed: must be finite"),
    (Departures, "liftoff_rule", "jump", r"controller\.departures\.liftoff_rule: expected one "
     r"of 'com-past-ankle', 'reaction'"),
    (Departures, "capture_point_landing", 1, r"controller\.departures\.capture_point_landing: "
     r"expected true or false"),
    (Departures, "hip_band", (0.7,), r"controller\.departures\.hip_band: expected 2 values"),
    (Departures, "lift_reward", math.inf, r"controller\.departures\.lift_reward: must be "
     r"finite"),
    (Solver, "method", "newton", r"controller\.solver\.method: expected one of"),
    (Solver, "max_iter", 0, r"controller\.solver\.max_iter: must be >= 1"),
])
def test_a_bad_value_names_its_dotted_key(group, key, bad, match):
    with pytest.raises(ConfigError, match=match):
        group(**{key: bad})


def test_cross_field_checks():
    with pytest.raises(ConfigError, match=r"controller\.paper\.beta_min: must be <= beta_max"):
        Paper(beta_min=7.0)
    with pytest.raises(ConfigError, match=r"controller\.architecture: expected one of"):
        ControllerConfig(architecture="parallel")


def test_off_values_that_are_allowed():
    assert Departures(swing_speed_cap=math.inf).swing_speed_cap == math.inf
    assert Departures(min_normal_force=-math.inf).min_normal_force == -math.inf
    assert Departures(hip_band=None).hip_band is None


def test_from_dict_takes_nested_tables_and_dotted_keys():
    a = ControllerConfig.from_dict({"departures": {"lift_reward": 100.0},
                                    "solver": {"max_iter": 5}})
    b = ControllerConfig.from_dict({"departures.lift_reward": 100.0, "solver.max_iter": 5})
    assert a == b
    assert a.departures.lift_reward == 100.0 and a.solver.max_iter == 5
    assert a.departures.w_torso_angle == Departures().w_torso_angle
    assert ControllerConfig().with_(**{"paper.speed": 0.2}).paper.speed == 0.2


def test_unknown_and_moved_keys_are_refused_by_name():
    with pytest.raises(ConfigError, match=r"controller\.departures\.lift: unknown key"):
        ControllerConfig.from_dict({"departures": {"lift": 1.0}})
    with pytest.raises(ConfigError, match=r"controller\.nonsense: unknown key"):
        ControllerConfig.from_dict({"nonsense": 1})
    with pytest.raises(ConfigError, match=r"controller\.w_torso_angle: this key moved to "
                       r"controller\.departures\.w_torso_angle"):
        ControllerConfig.from_dict({"w_torso_angle": 10.0})
    with pytest.raises(ConfigError, match=r"controller\.solver: expected a table"):
        ControllerConfig.from_dict({"solver": "ipopt"})
    for key in ("dt", "foot_length", "energy_of", "capture_overshoot_weight"):
        with pytest.raises(ConfigError, match=rf"controller\.{key}: removed"):
            ControllerConfig.from_dict({key: 1.0})
    # every flat key of the old configuration has a documented fate
    moved = {k: v for k, v in FLAT_KEYS.items() if v is not None}
    for old, new in moved.items():
        group, name = new.split(".")
        assert name in {f.name for f in fields(GROUPS[group])}, old


def test_scenario_toml_uses_nested_tables_and_rejects_flat_keys(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text('base = "noise"\n[controller.departures]\nw_torso_rate = 100.0\n'
                    '[controller.solver]\nmax_iter = 8\n')
    sc = get_scenario(good)
    assert sc.controller.departures.w_torso_rate == 100.0
    assert sc.controller.solver.max_iter == 8
    # the base's own controller table is kept (deep merge)
    assert sc.controller.estimate.measurement_filter == (0.05, 0.01)
    flat = tmp_path / "flat.toml"
    flat.write_text('base = "nominal"\n[controller]\nw_stance_speed = 400.0\n')
    with pytest.raises(ScenarioError, match=r"controller\.w_stance_speed: this key moved to "
                       r"controller\.weights\.w_stance_speed"):
        get_scenario(flat)
    bad = tmp_path / "bad.toml"
    bad.write_text('base = "nominal"\n[controller.paper]\nhorizon = -1\n')
    with pytest.raises(ScenarioError, match=r"controller\.paper\.horizon: must be >= 1"):
        get_scenario(bad)


def test_nominal_literal_is_built_from_literal():
    assert get_scenario("nominal-literal").controller == ControllerConfig.literal()
    with pytest.raises(ScenarioError, match=r"controller\.preset"):
        get_scenario({"controller": {"preset": "wild"}})


def test_to_dict_round_trips():
    cfg = ControllerConfig.literal().with_(**{"estimate.measurement_filter": [0.05, 0.01]})
    assert ControllerConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize(("data", "match"), [
    ({"t_max": "abc"}, r"t_max: expected a number"),
    ({"t_max": -1.0}, r"t_max: must be"),
    ({"seed": "x"}, r"seed: expected an integer"),
    ({"seed": 1.5}, r"seed: expected an integer"),
    ({"observer": {"c": -1}}, r"observer\.c: must be a finite number > 0"),
    ({"observer": {"c": "big"}}, r"observer\.c: expected a number"),
    ({"observer": {"gain": 5}}, r"observer\.gain: unknown key"),
])
def test_bad_scenario_values_are_named(data, match):
    with pytest.raises(ScenarioError, match=match):
        get_scenario(data)


def test_the_controller_takes_dt_from_its_caller():
    from biped_codegen.control import Controller

    with pytest.raises(ValueError, match=r"dt: the control interval must be a number > 0"):
        Controller(dt=0.0)


def test_the_plants_old_foot_keys_name_their_new_place():
    with pytest.raises(ScenarioError, match=r"plant\.foot_front: replaced by params\.toe"):
        get_scenario({"plant": {"foot_front": 0.2}})


def test_friction_on_absolute_names_its_replacement():
    with pytest.raises(ScenarioError, match=r"disturbances\[0\]\.on_absolute: replaced by "
                       r"space = \"generalized\""):
        get_scenario({"disturbances": [{"type": "JointFriction", "on_absolute": True}]})
