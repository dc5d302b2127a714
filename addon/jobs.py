"""Long traces off the main thread: a worker thread runs the core (which
releases the GIL); progress and the result come back through a queue that
the main thread drains from a timer or a modal operator. The worker never
touches bpy data; the main thread applies the result."""

from __future__ import annotations

import queue
import threading

import gravlensx

from .state import SESSION


class JobBusy(RuntimeError):
    """Another trace is still running: two at once are refused, not interleaved."""


class TraceJob:
    """One long job (a trace, or training fields) on a worker thread: `frame`
    has compute(progress) that touches no bpy data. At most one runs at a
    time (`start` refuses a second), so two jobs never write the same data.
    `progress` holds the latest arguments the work reported."""

    def __init__(self, frame):
        self.frame = frame
        self.progress: tuple = (0, 1)
        self.result = None
        self.error: BaseException | None = None
        self._cancel = threading.Event()
        self._events: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="GravLensX trace", daemon=True)

    def start(self) -> TraceJob:
        if running() is not None:
            raise JobBusy("a GravLensX job (trace or training) is already running; wait for it or cancel it (Esc)")
        SESSION.job = self
        self._thread.start()
        return self

    def _run(self) -> None:
        def on_progress(*args) -> bool:
            self._events.put(("progress", args))
            return not self._cancel.is_set()

        try:
            result = self.frame.compute(on_progress)
            if self._cancel.is_set():
                # Asked to stop before the work could see it (a short trace
                # ends before its first progress call): the result is dropped.
                raise gravlensx.Cancelled("cancelled")
            self._events.put(("done", result))
        except BaseException as e:  # Cancelled, or an error to report on the main thread
            self._events.put(("error", e))

    def cancel(self) -> None:
        self._cancel.set()

    def poll(self) -> bool:
        """Drain events (main thread). True once the job has finished."""
        finished = False
        while True:
            try:
                kind, value = self._events.get_nowait()
            except queue.Empty:
                return finished
            if kind == "progress":
                self.progress = value
            elif kind == "done":
                self.result, finished = value, True
            else:
                self.error, finished = value, True

    def wait(self, timeout: float | None = None) -> bool:
        self._thread.join(timeout)
        return self.poll() or not self._thread.is_alive()


def running() -> TraceJob | None:
    """The job still running, if any."""
    job = SESSION.job
    return job if job is not None and job._thread.is_alive() else None
