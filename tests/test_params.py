"""Parameter sets: presets, TOML files, replace, and the validation of every field."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hopper
from hopper.errors import HopperError, ParameterError

FIELDS = hopper.param_fields()
NAMES = [f["name"] for f in FIELDS]


def test_presets_load_and_differ() -> None:
    assert set(hopper.preset_names()) >= {"default", "paper"}
    default = hopper.Params.default()
    paper = hopper.Params.preset("paper")
    assert default == hopper.Params.preset("default")
    assert default != paper
    # The paper's printed static friction (21 N) is kept in the paper preset.
    assert paper.static_friction_n == 21.0
    assert paper.piston_area_m2 == pytest.approx(1.963e-3)


def test_replace_returns_a_new_object_and_keeps_the_old() -> None:
    p = hopper.Params.default()
    q = p.replace(leg_mass_kg=1.5, hose_flow_regime="turbulent")
    assert q.leg_mass_kg == 1.5 and q.hose_flow_regime == "turbulent"
    assert p.leg_mass_kg == hopper.Params.default().leg_mass_kg
    assert p.hose_flow_regime == "laminar"


def test_to_dict_round_trips_through_replace_and_toml(tmp_path) -> None:
    p = hopper.Params.preset("paper")
    d = p.to_dict()
    assert list(d)[: len(NAMES)] == NAMES
    assert hopper.Params.default().replace(**d) == p
    path = tmp_path / "robot.toml"
    path.write_text(p.to_toml())
    assert hopper.Params.from_toml(path) == p
    partial = tmp_path / "partial.toml"
    partial.write_text('base = "paper"\nbody_mass_kg = 1.4\n')
    assert hopper.Params.from_toml(partial) == p.replace(body_mass_kg=1.4)


def test_unknown_field_is_a_value_error_naming_it() -> None:
    with pytest.raises(ValueError, match="leg_mas") as info:
        hopper.Params.default().replace(leg_mas=1.0)
    assert isinstance(info.value, ParameterError) and isinstance(info.value, HopperError)
    assert info.value.name == "leg_mas"
    with pytest.raises(ParameterError, match="pwm_off_state"):
        hopper.Params.default().replace(pwm_off_state="half-open")
    with pytest.raises(ParameterError, match="nonsense_field"):
        hopper.Params.from_toml_str('base = "default"\nnonsense_field = 2.0\n')
    with pytest.raises(ParameterError, match="preset"):
        hopper.Params.preset("no-such-robot")


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_every_field_rejects_non_finite_values(name: str, bad: float) -> None:
    with pytest.raises(ValueError, match=name) as info:
        hopper.Params.default().replace(**{name: bad})
    assert info.value.name == name


@pytest.mark.parametrize("spec", FIELDS, ids=NAMES)
def test_every_field_rejects_values_outside_its_range(spec: dict) -> None:
    outside = []
    if math.isfinite(spec["min"]):
        outside.append(spec["min"] - 1.0 if spec["min_inclusive"] else spec["min"])
    if math.isfinite(spec["max"]):
        outside.append(spec["max"] + 1.0 if spec["max_inclusive"] else spec["max"])
    assert outside, f"{spec['name']} has no finite bound"
    for value in outside:
        with pytest.raises(ValueError, match=spec["name"]):
            hopper.Params.default().replace(**{spec["name"]: value})


def test_relations_between_fields_are_checked() -> None:
    p = hopper.Params.default()
    with pytest.raises(ParameterError, match="dynamic_friction_n"):
        p.replace(dynamic_friction_n=p.static_friction_n + 1.0)
    with pytest.raises(ParameterError, match="supply_pressure_pa"):
        p.replace(supply_pressure_pa=90_000.0)
    with pytest.raises(ParameterError, match="polytropic_chamber"):
        p.replace(polytropic_chamber=1.5)
    with pytest.raises(ParameterError, match="control_stroke_max_m"):
        p.replace(control_stroke_max_m=0.2)


def test_field_descriptions_map_paper_symbols() -> None:
    symbols = {f["name"]: f["paper_symbol"] for f in FIELDS}
    assert symbols["stop_stiffness_n_m"] == "K_x"
    assert symbols["valve_port_area_m2"] == "A_v"
    assert all(f["unit"] for f in FIELDS)


@settings(max_examples=60, deadline=None)
@given(name=st.sampled_from(NAMES), value=st.floats(allow_nan=True, allow_infinity=True))
def test_replace_never_crashes(name: str, value: float) -> None:
    """Any float for any field either gives a valid set or a ParameterError naming the field."""
    try:
        q = hopper.Params.default().replace(**{name: value})
    except ParameterError as err:
        # The field itself, or a related one whose message names it (a relation such as
        # dynamic_friction_n <= static_friction_n is reported on one side).
        assert err.name == name or (err.name in NAMES and f"{name} =" in str(err)), str(err)
    else:
        assert getattr(q, name) == value


def test_model_doc_maps_every_parameter() -> None:
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "model.md").read_text()
    for name in list(NAMES) + ["hose_flow_regime", "pwm_off_state"]:
        assert f"`{name}`" in doc, f"docs/model.md does not map {name}"


def test_params_pickle_and_copy_exactly() -> None:
    import copy
    import pickle

    params = hopper.Params.default().replace(body_mass_kg=1.2345678901234567, hose_flow_regime="laminar")
    assert pickle.loads(pickle.dumps(params)) == params
    assert copy.copy(params) == params and copy.deepcopy(params) == params
    result = hopper.simulate(params, hops=2, control=0.13)
    again = pickle.loads(pickle.dumps(result))
    np.testing.assert_array_equal(again.hops["apex_foot_height_m"], result.hops["apex_foot_height_m"])


def test_replace_takes_numpy_scalars_but_not_bools() -> None:
    params = hopper.Params.default()
    assert params.replace(body_mass_kg=np.float32(1.5)).body_mass_kg == 1.5
    assert params.replace(body_mass_kg=np.int64(2)).body_mass_kg == 2.0
    for bad in (True, [1.0], None, 1 + 2j):
        with pytest.raises(ParameterError, match="body_mass_kg"):
            params.replace(body_mass_kg=bad)


def test_a_malformed_parameter_file_names_the_file(tmp_path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text("stroke_m = \n")
    with pytest.raises(hopper.ParameterError, match=r"robot\.toml") as info:
        hopper.Params.from_toml(path)
    assert info.value.name == "toml"


def test_a_malformed_parameter_file_names_the_line(tmp_path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text('base = "default"\nbody_mass_kg = 1.0\nbody_mass_kg = 1.2\n')
    where = r"duplicate key at line 3, column 1: `body_mass_kg = 1.2`"
    with pytest.raises(hopper.ParameterError, match=where):
        hopper.Params.from_toml(path)
    path.write_bytes(b'base = "default"\n\xff\n')
    with pytest.raises(hopper.ParameterError, match=r"not UTF-8 text: byte 17 \(.*robot\.toml\)") as info:
        hopper.Params.from_toml(path)
    assert info.value.name == "toml"


def test_a_missing_parameter_file_is_a_file_not_found_error(tmp_path) -> None:
    path = tmp_path / "missing.toml"
    with pytest.raises(FileNotFoundError) as info:
        hopper.Params.from_toml(path)
    assert info.value.errno == 2 and info.value.filename == str(path)
    with pytest.raises(IsADirectoryError):
        hopper.Params.from_toml(tmp_path)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"stroke_m": 0.1}, "control_stroke_max_m = 0.145 m exceeds stroke_m = 0.1 m"),
        ({"atmospheric_pressure_pa": 3e5}, "supply_pressure_pa = 239220 Pa must exceed"),
        ({"static_friction_n": 1.0}, "dynamic_friction_n = 3 N exceeds static_friction_n = 1 N"),
    ],
)
def test_a_broken_relation_names_the_field_that_was_changed(change: dict, message: str) -> None:
    with pytest.raises(ParameterError, match=message) as info:
        hopper.Params.default().replace(**change)
    assert info.value.name == next(iter(change))


def test_tiny_values_in_messages_read_as_numbers() -> None:
    with pytest.raises(ParameterError, match=r"got 1e-20$"):
        hopper.simulate(hopper.Params.default(), hops=1, control=0.13, rtol=1e-20)
    with pytest.raises(ParameterError, match=r"5 is outside its physical range \[1, 2\]$"):
        hopper.Params.default().replace(polytropic_chamber=5.0)
