"""The vehicle's single executor: at most one motion drives its arms at any time.

A motion is a function of an abort event that steps the arms and returns when done or when the event is set.
``replace`` stops the running motion and waits for its thread to end before the new one starts; ``stop`` stops
it and waits. Each motion gets its own abort event, so a new motion can never clear the stop of an old one, and
both happen under one lock, so two callers cannot start motions side by side.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from agents.vehicle import VehicleModelError

log = logging.getLogger(__name__)

Motion = Callable[[threading.Event], None]


class MotionStuck(VehicleModelError):
    """A motion did not stop within the deadline after it was told to; no new motion is started."""


class Executor:
    """One motion at a time, for one vehicle's arms."""

    def __init__(self, name: str, stop_timeout: float = 5.0) -> None:
        self.name = name
        self.stop_timeout = stop_timeout
        self._lock = threading.Lock()  # held while stopping and starting: motions never overlap
        self._thread: threading.Thread | None = None
        self._abort = threading.Event()
        self._count_lock = threading.Lock()
        self.running = 0  # motions inside their function right now
        self.most_running = 0  # the largest ``running`` ever seen (1 when motions never overlapped)
        self.started = 0

    def _run(self, motion: Motion, abort: threading.Event) -> None:
        with self._count_lock:
            self.running += 1
            self.most_running = max(self.most_running, self.running)
        try:
            motion(abort)
        except Exception:  # the motion reports its own failures; this is the last line
            log.exception("%s: motion failed", self.name)
        finally:
            with self._count_lock:
                self.running -= 1

    def _stop_locked(self) -> bool:
        """Stop the running motion and wait for it; True when something was running."""
        t = self._thread
        if t is None or not t.is_alive():
            return False
        self._abort.set()
        t.join(self.stop_timeout)
        if t.is_alive():
            raise MotionStuck(f"{self.name}: the running motion did not stop within {self.stop_timeout:.1f} s")
        return True

    def replace(self, motion: Motion) -> bool:
        """Stop what runs (waiting for it), then start ``motion``; True when a motion was stopped."""
        with self._lock:
            stopped = self._stop_locked()
            abort = threading.Event()
            self._abort = abort
            t = threading.Thread(target=self._run, args=(motion, abort), daemon=True, name=self.name)
            self.started += 1
            t.start()
            self._thread = t  # only a started thread is ever seen by busy and join
            return stopped

    def stop(self) -> bool:
        """Stop the running motion and wait for it; True when something was running."""
        with self._lock:
            return self._stop_locked()

    @property
    def busy(self) -> bool:
        t = self._thread
        return t is not None and t.is_alive()

    def join(self, timeout: float | None = None) -> bool:
        """Wait for the running motion to end by itself; True when none runs."""
        t = self._thread
        if t is not None:
            t.join(timeout)
        return not self.busy
