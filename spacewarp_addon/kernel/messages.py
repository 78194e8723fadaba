"""How messages show values a user gave: quoted, on one line, and short."""

from __future__ import annotations

#: The most characters of one value a message shows; of a file's path.
SHOWN_LENGTH = 60
PATH_LENGTH = 300


def shown(value: object, limit: int = SHOWN_LENGTH) -> str:
    """``value`` as a message shows it: its ``repr()`` (a newline or another
    control character shows as its escape, so no value forges a line of its
    own), cut to ``limit`` characters with "..." where it was cut."""
    if isinstance(value, str) and len(value) > 4 * limit:
        value = value[: 4 * limit]  # repr() of a few megabytes costs as much
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
