"""The add-on's state for one Blender session, in one object (`SESSION`):
what the render handlers, the live preview and the background jobs remember
between calls. Plain data: importing this module touches nothing in Blender.
Opening a file resets it (handlers.on_load_post), so nothing from the
previous file keeps drawing or is mistaken for a trace of the new one."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class PreviewState:
    """The live viewport preview (preview.py)."""

    on: bool = False
    job: Any = None  # the jobs.TraceJob tracing the current view
    key: str | None = None  # the view the last started trace was of (its full-size frame's key)
    coarse: bool = False  # that trace was the view's coarse one: the full-size one is to come
    pixels: Any = None  # (H, W, 4) float32, bottom row first
    texture: Any = None  # gpu texture of `pixels`, made when first drawn
    handle: Any = None  # the SpaceView3D draw handler
    error: str | None = None


@dataclass
class Session:
    # The last frame traced for a render (frame.py): its key, the core's
    # stats, and the message of the last frame that could not be traced.
    last_key: str | None = None
    last_stats: dict | None = None
    last_error: str | None = None
    last_error_lines: tuple[str, str] | None = None  # (what: field, message)
    # True between render_init and render_complete/cancel.
    rendering: bool = False
    # The render thread's progress line, and what the status bar shows now.
    progress_text: str | None = None
    progress_shown: str | None = None
    preview: PreviewState = field(default_factory=PreviewState)
    # How the last Install torch ended (the Preferences show it).
    install_message: str | None = None
    # The one jobs.TraceJob that may run at a time (kept across a reset while
    # its thread still runs, so a second job is still refused).
    job: Any = None

    def forget_frames(self) -> None:
        """The next frame is traced again (settings or the file changed)."""
        self.last_key = None
        self.last_stats = None

    def forget_all(self) -> None:
        """Everything back to its defaults but the job, whose thread may still run."""
        self.__dict__.update(Session(job=self.job).__dict__)


SESSION = Session()
