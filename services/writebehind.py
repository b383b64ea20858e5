"""A binary file whose bytes go to the disk from a thread of their own, promptly and with errors kept.

The disk thread hands every batch to the OS as soon as it has it (so a process killed with -9 loses only what
was still waiting here, bounded by ``max_pending`` bytes), and a write error is kept and raised by the next call
of any kind: a full disk is never silent.

Where the file system allows it, the whole 4 KiB blocks of each batch are written with ``O_DIRECT`` from an
aligned buffer, and only the batch's last partial block through the page cache (it is written again, whole, with
the next batch). A recorder writes ~150 MB/s at two 15 Hz cameras; through the page cache that cost this
project's machine 0.64-0.78 of a core of kernel time, direct 0.03 of a core for the copy into the aligned buffer
(benchmarks/RESULTS.md, "The recorder's writes"). The file's size is always that of the bytes written; readers
see them as usual. Where ``O_DIRECT`` is refused (tmpfs, some network file systems), every byte goes through the
page cache as before.
"""

from __future__ import annotations

import collections
import errno
import mmap
import os
import stat
import threading
from pathlib import Path

ALIGN = 4096  # bytes: the block size direct writes are aligned to (a multiple of every logical block size in use)
STAGE = 8 * 2**20  # bytes of the aligned staging buffer (a multiple of ALIGN), beside the recorder's budget
_MODES = {"wb": os.O_WRONLY | os.O_CREAT | os.O_TRUNC, "xb": os.O_WRONLY | os.O_CREAT | os.O_EXCL}


class _Disk:
    """Where the disk thread's bytes go: whole blocks direct when the file system takes it, the rest buffered.

    The staging buffer holds the file's bytes from ``base`` (a multiple of ALIGN) on: its whole blocks are
    written direct when it fills and at the end of each batch; what is left of a block is written through the
    page cache at the end of the batch and kept at the buffer's start, to go out whole with the next one."""

    def __init__(self, path: Path, mode: str) -> None:
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {sorted(_MODES)}, got {mode!r}")
        cloexec = getattr(os, "O_CLOEXEC", 0)
        self.fd = os.open(path, _MODES[mode] | cloexec, 0o644)
        self.direct_fd: int | None = None
        self._regular = stat.S_ISREG(os.fstat(self.fd).st_mode)  # a pipe or a device is written in turn, no offsets
        if self._regular and hasattr(os, "O_DIRECT"):
            try:
                self.direct_fd = os.open(path, os.O_WRONLY | os.O_DIRECT | cloexec)
            except OSError:  # not on this file system: buffered only
                self.direct_fd = None
        self._buf = mmap.mmap(-1, STAGE) if self.direct_fd is not None else None  # page-aligned
        self._base = 0
        self._fill = 0

    @property
    def size(self) -> int:
        """Bytes handed to the OS."""
        return self._base + self._fill

    def write(self, batch: list[bytes]) -> None:
        if self._buf is None:
            for b in batch:
                _write_all(self.fd, memoryview(b), self.size if self._regular else None)
                self._base += len(b)
            return
        for b in batch:
            data = memoryview(b)
            while data:
                n = min(STAGE - self._fill, len(data))
                self._buf[self._fill : self._fill + n] = data[:n]
                self._fill += n
                data = data[n:]
                if self._fill == STAGE:
                    self._whole_blocks()
        self._whole_blocks()
        if self._fill:
            with memoryview(self._buf) as view:
                _write_all(self.fd, view[: self._fill], self._base)

    def _whole_blocks(self) -> None:
        assert self._buf is not None
        whole = self._fill // ALIGN * ALIGN
        if not whole:
            return
        with memoryview(self._buf) as view:
            try:
                _write_all(self.direct_fd if self.direct_fd is not None else self.fd, view[:whole], self._base)
            except OSError as exc:
                if exc.errno != errno.EINVAL or self.direct_fd is None:
                    raise  # the disk's error, kept by the caller
                self._no_direct()  # direct I/O refused after all: the same bytes through the page cache
                _write_all(self.fd, view[:whole], self._base)
        rest = self._fill - whole
        self._buf.move(0, whole, rest)
        self._base += whole
        self._fill = rest

    def _no_direct(self) -> None:
        if self.direct_fd is not None:
            os.close(self.direct_fd)
            self.direct_fd = None

    def close(self) -> None:
        self._no_direct()
        if self._buf is not None:
            self._buf.close()
            self._buf = None
        os.close(self.fd)


def _write_all(fd: int, data: memoryview, offset: int | None) -> None:
    """All of ``data`` at ``offset`` (None: at the descriptor's position, for pipes and devices)."""
    while data:
        n = os.write(fd, data) if offset is None else os.pwrite(fd, data, offset)
        if n <= 0:
            raise OSError(errno.EIO, f"a write of {len(data)} bytes wrote nothing")
        data = data[n:]
        if offset is not None:
            offset += n


class WriteBehindFile:
    """``write`` queues bytes (blocking while more than ``max_pending`` wait); the disk thread writes them.

    ``tell`` counts the bytes accepted. ``flush`` does not wait: the disk thread writes and flushes to the OS
    on its own, as fast as the disk takes it; ``drain`` waits until everything accepted is in the OS.
    ``close`` drains, then closes. The file is opened with ``mode`` ("xb": refuse an existing file).
    """

    def __init__(self, path: Path, max_pending: int = 64 * 1024 * 1024, *, mode: str = "wb") -> None:
        self._disk = _Disk(path, mode)  # closed in close()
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
                self._disk.close()
            except OSError as exc:  # the file could not be closed either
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
                    self._disk.write(batch)  # into the OS now: a kill -9 loses only what is still queued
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
