"""The one input error and the one JSON reader (kernel/errors.py): what the
user is told, and which errors are not the user's."""

import numpy as np
import pytest

from spacewarp_addon.kernel import FFDWeights, Lattice
from spacewarp_addon.kernel.errors import InputError, RestLatticeChanged, parse_json
from spacewarp_addon.kernel.paths import PathMap, Travel
from spacewarp_addon.kernel.preset import Preset
from spacewarp_addon.kernel.variations import draw_variation


@pytest.mark.parametrize(
    ("document", "message"),
    [
        (b"\xff\xfe[1]", "the file is not UTF-8 text"),
        ('{"a": 1, "b": {"c": 2, "c": 3}}', "the file has a duplicate key 'c'"),
        ("[1, 2", "the file is not valid JSON (Expecting ',' delimiter: line 1 column 6 (char 5))"),
        ("[" + "9" * 5000 + "]", "the file holds a number too long to read"),
        ("[" * 100_000 + "]" * 100_000, "the file is nested too deeply"),
    ],
)
def test_parse_json_names_what_is_wrong_in_one_line(document, message):
    with pytest.raises(InputError) as error:
        parse_json(document, "the file")
    assert str(error.value) == message


def test_parse_json_reads_text_and_bytes_alike():
    assert parse_json('{"a": [1, 2.5, null]}', "x") == {"a": [1, 2.5, None]}
    assert parse_json('{"a": "\u00e9"}'.encode(), "x") == {"a": "\u00e9"}


def test_a_preset_naming_a_key_twice_is_refused_as_the_batch_refuses_it():
    good = Preset.from_json(Preset.from_dict(_preset()).to_json())
    assert good.resolution == (2, 2, 2)
    text = '{"format": "spacewarp-preset", "format": "spacewarp-preset"}'
    with pytest.raises(InputError, match=r"^the preset has a duplicate key 'format'$"):
        Preset.from_json(text)
    with pytest.raises(InputError, match=r"^the preset is not valid JSON \(Expecting value"):
        Preset.from_json("")


def _preset() -> dict:
    return {
        "format": "spacewarp-preset",
        "version": 1,
        "resolution": [2, 2, 2],
        "interpolation": "BEZIER",
        "padding": 0.1,
        "orientation": "WORLD",
        "offsets": np.zeros((2, 2, 2, 3)).tolist(),
    }


def test_an_input_error_message_is_one_line():
    assert str(InputError("control 'a\nb': no object")) == "control 'a\\nb': no object"


def test_a_lattice_object_scaled_flat_is_an_input_error():
    flat = np.diag([1.0, 1.0, 0.0, 1.0])
    with pytest.raises(InputError, match="zero size along an axis"):
        Lattice(flat, np.full(3, -0.5), np.ones(3), np.zeros((2, 2, 2, 3)))
    points = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(2, 2, 2)).points.copy()
    points[0, 0, 0, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        Lattice(np.eye(4), np.zeros(3), np.ones(3), points)


def test_a_path_or_a_variation_that_cannot_be_made_is_an_input_error():
    still = np.zeros((10, 3))
    path = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    with pytest.raises(InputError, match="does not travel"):
        PathMap.of(Travel.of(still), path)
    rest = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(3, 3, 3))
    with pytest.raises(InputError, match="amount: expected"):
        draw_variation(rest, np.random.default_rng(0), 2.0)


def test_weights_for_another_rest_lattice_are_no_input_error():
    base = Lattice.from_box([0, 0, 0], [1, 1, 1], resolution=(3, 3, 3))
    weights = FFDWeights(base, np.full((4, 3), 0.5))
    other = Lattice.from_box([0, 0, 0], [2, 1, 1], resolution=(3, 3, 3))
    with pytest.raises(RestLatticeChanged, match="another rest lattice") as error:
        weights.deform(other)
    assert not isinstance(error.value, InputError)
    np.testing.assert_allclose(weights.deform(base), np.full((4, 3), 0.5))
