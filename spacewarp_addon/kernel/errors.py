"""The one error type for input that cannot be warped, and the one reader of
the JSON documents a user gives (presets, points, jobs files).

``InputError`` is raised where bad input is found, anywhere below ui/ and
scripts/, and caught once where a user action ends: an operator reports it
(nothing changed), the batch exits 2 with it (nothing written). Every other
exception is a bug and is never turned into a user message.
"""

from __future__ import annotations

import json

from .messages import shown


class InputError(ValueError):
    """The user's input cannot be warped; the message (one line) says why."""

    def __str__(self) -> str:
        # A name quoted from elsewhere never makes a line of its own.
        return super().__str__().replace("\r", "\\r").replace("\n", "\\n")


class RestLatticeChanged(ValueError):
    """Weights prepared for one rest lattice were given another (its matrix,
    grid, resolution or interpolation differ): compute them again. Not an
    input error: what the live preview catches to prepare its weights anew."""


class _DuplicateKey(Exception):
    """A JSON object names a key twice (json.loads would keep the last silently)."""


def _no_duplicate_keys(pairs: list) -> dict:
    out = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def parse_json(document: str | bytes, what: str) -> object:
    """The value of the JSON ``document`` (text, or UTF-8 bytes). InputError,
    its message starting with ``what`` (e.g. "the preset"), for a document that
    is not UTF-8, not JSON, names a key twice in one object, holds an integer
    literal too long to convert, or is nested too deeply; never another error."""
    try:
        text = document.decode("utf-8") if isinstance(document, bytes) else document
        return json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except UnicodeDecodeError:
        raise InputError(f"{what} is not UTF-8 text") from None
    except _DuplicateKey as error:
        raise InputError(f"{what} has a duplicate key {shown(error.args[0])}") from None
    except json.JSONDecodeError as error:
        raise InputError(f"{what} is not valid JSON ({error})") from None
    except ValueError:  # an integer literal of more digits than Python converts
        raise InputError(f"{what} holds a number too long to read") from None
    except RecursionError:
        raise InputError(f"{what} is nested too deeply") from None
