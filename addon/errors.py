"""One error type and one way to fail. A scene the add-on cannot trace
raises `SceneError` (gravlensx's own: `field` names the setting at fault,
`message` says how, str() is "field: message"), wherever it is found: in
the core or while reading bpy data. Every callback Blender makes into the
add-on (app handlers, timers, draw callbacks, property updates) runs its body
under `guarded`, so it never prints a traceback: one line on the console (for
farm logs), and the message in the GravLensX panel and the status bar."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from gravlensx import SceneError

from .state import SESSION

__all__ = ["SceneError", "guarded", "last_error", "last_error_lines", "message", "report"]


def report(what: str, error: BaseException) -> None:
    """Record `error` from `what` (the panel's heading): a scene error with
    its field and message as they are, anything else with its type."""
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


def last_error() -> str | None:
    """The message of the last thing that failed (for the UI)."""
    return SESSION.last_error


def last_error_lines() -> tuple[str, str] | None:
    """The last failure as (what and its field, the message), for the panel."""
    return SESSION.last_error_lines if SESSION.last_error else None
