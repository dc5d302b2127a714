"""How every callback Blender makes into the add-on (app handlers, timers,
draw callbacks, property updates) fails: never with a traceback on the
console, but with one line there (for farm logs) and the message in the
GravLensX panel and the status bar (`SESSION.last_error`, shown by
render.show_progress)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from .session import SESSION


def report(what: str, error: BaseException) -> None:
    """Record `error` from `what` (the panel's heading): a scene error
    (gravlensx.SceneError, export.ExportError) with its field and message as
    they are, anything else with its type."""
    field = getattr(error, "field", None)
    text = getattr(error, "message", None)
    if isinstance(error, ValueError) and isinstance(field, str) and isinstance(text, str):
        heading = f"{what}: {field}" if field else what
    else:
        heading, text = what, message(error)
    SESSION.last_error = f"{heading}: {text}"
    SESSION.last_error_lines = (heading, text)
    print(f"GravLensX: {SESSION.last_error}")


def message(e: BaseException) -> str:
    """A scene error's own message (it names the field); anything else with its type."""
    return str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"


@contextlib.contextmanager
def guarded(what: str) -> Iterator[None]:
    """Run a callback's body; an error in it is reported as `what: field: message`."""
    try:
        yield
    except Exception as e:
        report(what, e)
