"""Long traces off the main thread: a worker thread runs the core (which
releases the GIL); progress and the result come back through a queue that
the main thread drains from a timer or a modal operator. The worker never
touches bpy data; the main thread applies the result."""

from __future__ import annotations

import queue
import threading


class TraceJob:
    def __init__(self, frame):
        self.frame = frame
        self.progress = (0, 1)
        self.result = None
        self.error: BaseException | None = None
        self._cancel = threading.Event()
        self._events: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="GravLensX trace", daemon=True)

    def start(self) -> "TraceJob":
        self._thread.start()
        return self

    def _run(self) -> None:
        def on_progress(done: int, total: int) -> bool:
            self._events.put(("progress", (done, total)))
            return not self._cancel.is_set()

        try:
            self._events.put(("done", self.frame.compute(on_progress)))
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
