"""A binary file whose bytes go to the disk from a thread of their own, promptly and with errors kept.

Writing a 6.6 MB camera cloud costs the kernel ~10 ms of CPU on a growing file; done here, outside the GIL, it
overlaps with decoding the next message. The disk thread hands every batch to the OS as soon as it has it (so a
process killed with -9 loses only what was still waiting here, bounded by ``max_pending`` bytes), and a write
error is kept and raised by the next call of any kind: a full disk is never silent.
"""

from __future__ import annotations

import collections
import threading
from pathlib import Path
from typing import IO


class WriteBehindFile:
    """``write`` queues bytes (blocking while more than ``max_pending`` wait); the disk thread writes them.

    ``tell`` counts the bytes accepted. ``flush`` does not wait: the disk thread writes and flushes to the OS
    on its own, as fast as the disk takes it; ``drain`` waits until everything accepted is in the OS.
    ``close`` drains, then closes. The file is opened with ``mode`` ("xb": refuse an existing file).
    """

    def __init__(self, path: Path, max_pending: int = 64 * 1024 * 1024, *, mode: str = "wb") -> None:
        self._file: IO[bytes] = open(path, mode)  # noqa: SIM115 - closed in close()
        self._pending: collections.deque[bytes] = collections.deque()
        self._pending_bytes = 0
        self._max_pending = max_pending
        self._offset = 0
        self._cond = threading.Condition()
        self._closing = False
        self._busy = False  # the disk thread holds bytes it has not written yet
        self._error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="recorder:file", daemon=True)
        self._thread.start()

    @property
    def pending_bytes(self) -> int:
        """Bytes accepted and not yet handed to the OS."""
        return self._pending_bytes

    @property
    def error(self) -> OSError | None:
        return self._error

    def write(self, data: bytes | bytearray | memoryview) -> int:
        chunk = data if isinstance(data, bytes) else bytes(data)
        with self._cond:
            self._raise_error()
            while self._pending_bytes > self._max_pending and self._error is None:
                self._cond.wait()
            self._raise_error()
            self._pending.append(chunk)
            self._pending_bytes += len(chunk)
            self._offset += len(chunk)
            self._cond.notify_all()
        return len(chunk)

    def tell(self) -> int:
        return self._offset

    def flush(self) -> None:
        """Raise a pending write error; the bytes themselves are on their way (see ``drain``)."""
        with self._cond:
            self._raise_error()

    def drain(self, timeout: float | None = None) -> bool:
        """Wait until everything accepted is in the OS (True), or ``timeout`` passed (False); raises its error."""
        with self._cond:
            done = self._cond.wait_for(lambda: not (self._pending or self._busy) or self._error is not None, timeout)
            self._raise_error()
            return done

    def close(self) -> None:
        try:
            self.drain()
        finally:
            with self._cond:
                self._closing = True
                self._cond.notify_all()
            self._thread.join()
            try:
                self._file.close()
            except OSError as exc:  # the buffered tail could not be written either
                if self._error is None:
                    self._error = exc
                    raise

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._closing:
                    self._cond.wait()
                if not self._pending:
                    return
                batch = list(self._pending)
                self._pending.clear()
                self._busy = True
            size = sum(len(b) for b in batch)
            error: OSError | None = None
            if self._error is None:  # after an error the file is broken: what follows is dropped, not retried
                try:
                    for b in batch:
                        self._file.write(b)
                    self._file.flush()  # into the OS now: a kill -9 loses only what is still queued
                except OSError as exc:
                    error = exc
            with self._cond:
                if error is not None and self._error is None:
                    self._error = error
                self._busy = False
                self._pending_bytes -= size
                self._cond.notify_all()

    def _raise_error(self) -> None:
        if self._error is not None:
            raise self._error
