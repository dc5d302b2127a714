"""The exception every bad input raises, from Python or from the Rust core.

The extension modules instantiate :class:`SceneError` themselves (they import
it from here), so a caller catches one type and reads the offending field
without parsing the message. A setting or argument of the wrong type raises
:class:`SceneTypeError`, a SceneError that is also a TypeError.
"""

from __future__ import annotations


class SceneError(ValueError):
    """Bad input. ``field`` names what is wrong ("black_holes[0].mass",
    "camera.width", "tolerance"; empty when the input as a whole is at fault),
    ``message`` says how. ``str()`` is "field: message"."""

    field: str
    message: str

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}" if field else message)
        self.field = field
        self.message = message

    def __reduce__(self) -> tuple[type[SceneError], tuple[str, str]]:
        return (type(self), (self.field, self.message))


class SceneTypeError(SceneError, TypeError):
    """A SceneError for a value of the wrong type (a setting given as a list,
    a scene that is a number): also a TypeError, as Python's own refusal of
    a wrong type is, so ``except TypeError`` catches it too."""
