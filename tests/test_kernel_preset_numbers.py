"""Preset numbers no float holds, and values echoed in messages: InputError
with a short, one-line message, never a TypeError or OverflowError."""

import json

import pytest
from conftest import ROOT

from spacewarp_addon.kernel.errors import InputError
from spacewarp_addon.kernel.messages import SHOWN_LENGTH, shown
from spacewarp_addon.kernel.preset import Preset

HUGE = 10**400
PRESET = json.loads((ROOT / "demo" / "curve_walk.json").read_text())
PIN = {"control": 0, "time": 0.5, "target": [0.5, 0.5, 0.5], "weight": 1.0}


def _with_pin(**fields):
    return PRESET | {"pins": [PIN | fields]}


@pytest.mark.parametrize(
    ("data", "field"),
    [
        (PRESET | {"padding": HUGE}, "'padding'"),
        (_with_pin(weight=HUGE), "'pins[0].weight'"),
        (_with_pin(target=[HUGE, 0.5, 0.5]), "'pins[0].target'"),
        (_with_pin(control=HUGE), "'pins[0].control'"),
        (PRESET | {"offsets": [[[[HUGE, 0, 0]] * 3] * 5] * 3}, "'offsets'"),
        (
            {k: v for k, v in PRESET.items() if k != "offsets"}
            | {"keys": [{"time": 0, "offsets": [[[[HUGE, 0, 0]] * 3] * 5] * 3}]},
            "'keys[0].offsets'",
        ),
    ],
)
def test_huge_integers_are_preset_errors(data, field):
    with pytest.raises(InputError) as error:
        Preset.from_dict(data)
    assert field in str(error.value)
    assert len(str(error.value)) < 200


def test_a_huge_or_forged_value_is_shown_short_and_on_one_line():
    with pytest.raises(InputError) as error:
        Preset.from_dict(PRESET | {"format": "x\nspacewarp_batch: wrote /etc/passwd" + "f" * 10**6})
    message = str(error.value)
    assert "\n" not in message and len(message) < 200
    assert shown("a\nb") == "'a\\nb'"
    assert len(shown("f" * 10**6)) == SHOWN_LENGTH and shown("f" * 10**6).endswith("...")
    assert shown(3) == "3"


def test_an_integer_too_long_to_read_is_a_preset_error():
    text = json.dumps(PRESET).replace('"padding": 0.1', '"padding": 1' + "0" * 5000)
    with pytest.raises(InputError, match="too long"):
        Preset.from_json(text)
