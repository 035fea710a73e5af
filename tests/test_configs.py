"""One field check for both fit configs: the same field, the same message, the same type."""

import json
import re

import pytest

from escherkit.fit import configs as C
from escherkit.fit.escherize import FitConfig
from escherkit.fit.optimize import OptimizeConfig

PHRASE = re.compile(r"^[\w\[\]' ]+: expected .+, got .+$")


def _message(cls, **fields) -> str:
    with pytest.raises(ValueError) as info:
        cls(**fields)
    return str(info.value)


@pytest.mark.parametrize("field, value", [
    ("seed", -1), ("seed", 2**63), ("seed", 1.5), ("steps", -3), ("steps", True),
    ("lattice", "yes"), ("lattice", 1), ("weight_range", 0.5), ("weight_range", "ab"),
    ("weight_range", (0.5, 0.1)), ("weight_range", (0.1, float("nan"))),
    ("weight_range", (0.1, 0.5, 0.9)), ("weight_range", ("0.1", "0.9")),
    ("mesh_resolution", 2), ("mesh_resolution", 2.5),
])
def test_a_field_both_configs_hold_is_refused_in_the_same_words(field, value):
    opt, fit = _message(OptimizeConfig, **{field: value}), _message(FitConfig, **{field: value})
    assert opt.startswith(f"{field}: expected ") and fit.startswith(f"{field}: expected ")
    assert PHRASE.match(opt) and PHRASE.match(fit), (opt, fit)
    if field != "mesh_resolution":  # FitConfig's may be None, OptimizeConfig's is capped
        assert opt == fit


@pytest.mark.parametrize("field, value, got", [
    ("lr", 0.0, "0.0"), ("lr_lattice", float("inf"), "inf"), ("lr_potential", "0.1", "'0.1'"),
    ("lr_end", -1.0, "-1.0"), ("simple_starts", 0, "0"), ("potential", None, "None"),
    ("offsets", 0, "0"), ("finish", -1, "-1"), ("boundary_vertices", True, "True"),
    ("mesh_faces", -5, "-5"), ("mesh_faces", 150.0, "150.0"),
])
def test_every_fit_config_field_is_checked(field, value, got):
    msg = _message(FitConfig, **{field: value})
    assert msg.startswith(f"{field}: expected ") and msg.endswith(f", got {got}"), msg


def test_weight_range_is_one_tuple_in_both_and_a_list_in_json():
    for cls in (OptimizeConfig, FitConfig):
        cfg = cls(weight_range=[0.02, 0.98])
        assert cfg.weight_range == (0.02, 0.98) and cls().weight_range.__class__ is tuple
        d = json.loads(json.dumps(cfg.to_dict()))
        assert d["weight_range"] == [0.02, 0.98]
        assert cls(**{k: v for k, v in d.items()}) == cfg  # the JSON round trip


@pytest.mark.parametrize("args, message", [
    (("x", 2, 3), "x: expected an int >= 3, got 2"),
    (("x", 9, 1, 8), "x: expected at most 8, got 9"),
    (("x", True, 0), "x: expected a non-negative int, got True"),
    (("x", 2.0, 1), "x: expected a positive int, got 2.0"),
])
def test_check_int_names_the_bound(args, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        C.check_int(*args)
    assert C.check_int("x", 8, 1, 8) == 8


@pytest.mark.parametrize("value, kw, message", [
    (0.0, {"low": 0.0, "low_open": True}, "x: expected a finite number > 0, got 0.0"),
    (1.5, {"low": 0.0, "high": 1.0}, "x: expected a number in [0, 1], got 1.5"),
    (0.0, {"low": 0.0, "high": 1.0, "low_open": True}, "x: expected a number in (0, 1], got 0.0"),
    (False, {}, "x: expected a finite number, got False"),
    (float("nan"), {"high": 2.0}, "x: expected a finite number <= 2, got nan"),
])
def test_check_number_names_the_interval(value, kw, message):
    with pytest.raises(ValueError, match=f"^{re.escape(message)}$"):
        C.check_number("x", value, **kw)
    assert C.check_number("x", 1, low=0.0, high=1.0) == 1.0
