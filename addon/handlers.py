"""How every callback Blender makes into the add-on (app handlers, timers,
draw callbacks, property updates) fails: never with a traceback on the
console, but with one line there (for farm logs) and the message in the
GravLensX panel and the status bar (`SESSION.last_error`, shown by
render.show_progress)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from .session import SESSION


def report(message: str) -> None:
    SESSION.last_error = message
    print(f"GravLensX: {message}")


def message(e: BaseException) -> str:
    """A scene error's own message (it names the field); anything else with its type."""
    return str(e) if isinstance(e, ValueError) else f"{type(e).__name__}: {e}"


@contextlib.contextmanager
def guarded(what: str) -> Iterator[None]:
    """Run a callback's body; an error in it is reported as `what: message`."""
    try:
        yield
    except Exception as e:
        report(f"{what}: {message(e)}")
