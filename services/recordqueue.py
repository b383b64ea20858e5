"""The recorder's queue between Zenoh's callback and its writer: bounded in bytes and in lag, never silent.

Policy (stated in the recorder's status and in the file's ``twingrasp.recorder`` metadata):

- Every message that is not a camera frame is kept, as long as the whole queue stays within ``budget`` bytes.
- A camera frame is *shed* (not queued) when queuing it would take the camera frames past their share of the
  budget (``budget - reserve``), or when the writer is ``max_lag`` seconds behind: the oldest queued message has
  waited that long, or the bytes queued ahead of the frame would take that long to write at the writer's
  measured speed (which catches a burst that arrives all at once). A frame queued behind such a backlog would be
  lost by a kill -9 anyway. The newest frame is the one shed; those already queued are written.
- Shed frames are counted per key, and each leaves a marker in the queue (its key, receive time and the stamp
  and seq read from the head of its JSON), which the writer records on a ``twingrasp.shed`` channel: a reader
  knows which frame is missing and why.
- A message on a camera key that is no bigger than a marker is kept like a non-camera message: shedding it
  would save nothing, and it is typically a malformed message, the evidence of a fault.
- Should non-camera messages ever fill the whole budget, they are shed and counted the same way: memory is
  bounded whatever arrives.
"""

from __future__ import annotations

import re
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from services.bus import RawSample
from services.recordoptions import DEFAULT_BUDGET, DEFAULT_MAX_LAG

MARKER_BYTES = 256  # what a shed marker is charged against the budget
SPEED_SAMPLE_BYTES = 1 << 20  # the writer's speed is re-measured over every MiB it drains without pausing
INITIAL_SECONDS_PER_BYTE = 1 / 200e6  # until measured: 200 MB/s
_HEAD = re.compile(rb'"(stamp|seq)":(\d{1,20})')


@dataclass(frozen=True)
class ShedMarker:
    """A camera frame the recorder did not keep."""

    key: str
    recv_ns: int
    stamp: int  # the frame's own stamp, read from its JSON head (0 when not found)
    seq: int
    size: int  # bytes of the frame
    reason: str  # "budget" or "lag"


def sniff_head(payload: bytes) -> tuple[int, int]:
    """stamp and seq of a message's JSON without decoding it (the top-level fields come first; 0 if absent)."""
    found: dict[bytes, int] = {}
    for m in _HEAD.finditer(payload, 0, 512):
        found.setdefault(m.group(1), int(m.group(2)))
    stamp, seq = found.get(b"stamp", 0), found.get(b"seq", 0)
    return (stamp if stamp < 2**64 else 0), (seq if seq < 2**63 else 0)


@dataclass
class QueueStats:
    queued_bytes: int = 0
    peak_bytes: int = 0
    shed: dict[str, int] = field(default_factory=dict)  # key -> frames shed
    shed_bytes: int = 0
    shed_by_reason: dict[str, int] = field(default_factory=dict)


class SampleQueue:
    """FIFO of samples and shed markers with the policy above; ``get`` blocks, ``close`` ends it."""

    def __init__(
        self,
        budget: int = DEFAULT_BUDGET,
        max_lag: float = DEFAULT_MAX_LAG,
        *,
        is_camera: object = None,
        reserve: int | None = None,
        downstream_bytes: object = None,
    ) -> None:
        if budget <= 0:
            raise ValueError(f"the recorder's memory budget must be positive, got {budget}")
        self.budget = budget
        self.reserve = reserve if reserve is not None else budget // 8  # kept for non-camera messages
        self.max_lag = max_lag
        self._is_camera = is_camera if callable(is_camera) else (lambda key: key.endswith("/camera/points"))
        self._items: deque[RawSample | ShedMarker] = deque()
        self._cond = threading.Condition()
        self._closed = False
        self.stats = QueueStats()
        self.seconds_per_byte = INITIAL_SECONDS_PER_BYTE  # the writer's measured drain speed (EWMA)
        self._downstream = downstream_bytes if callable(downstream_bytes) else (lambda: 0)  # bytes still to write
        self._last_get = 0.0  # monotonic time the writer took its last item
        self._last_bytes = 0  # and that item's size
        self._acc_bytes = 0
        self._acc_seconds = 0.0

    def policy(self) -> str:
        return (
            f"budget {self.budget / 2**20:.0f} MiB ({self.reserve / 2**20:.0f} MiB kept for non-camera messages); "
            f"the newest camera frame is shed beyond it or when the writer is {self.max_lag:g} s behind"
        )

    def put(self, sample: RawSample) -> bool:
        """Queue ``sample`` or shed it (False); never blocks the caller (Zenoh's thread)."""
        size = len(sample.payload)
        # a payload no bigger than the marker that would stand for it is kept like a state: shedding it would
        # save nothing and lose what it was (on a camera key, typically a malformed message: a fault's evidence)
        camera = size > MARKER_BYTES and self._is_camera(sample.key)
        with self._cond:
            if self._closed:
                return False
            reason = self._reason(size, camera, sample.recv_ns)
            if reason is None:
                self._items.append(sample)
                self._add(size)
                self._cond.notify()
                return True
            st = self.stats
            st.shed[sample.key] = st.shed.get(sample.key, 0) + 1
            st.shed_bytes += size
            st.shed_by_reason[reason] = st.shed_by_reason.get(reason, 0) + 1
            if st.queued_bytes + MARKER_BYTES <= self.budget:
                stamp, seq = sniff_head(sample.payload)
                self._items.append(ShedMarker(sample.key, sample.recv_ns, stamp, seq, size, reason))
                self._add(MARKER_BYTES)
                self._cond.notify()
            return False

    def _reason(self, size: int, camera: bool, now_ns: int) -> str | None:
        queued = self.stats.queued_bytes
        if not camera:
            return None if queued + size <= self.budget else "budget"
        if queued + size > self.budget - self.reserve:
            return "budget"
        if self._items and now_ns - self._oldest_ns() > self.max_lag * 1e9:
            return "lag"
        if (queued + self._downstream()) * self.seconds_per_byte > self.max_lag:
            return "lag"
        return None

    def _measure(self, now: float, waited: bool) -> None:
        """Time from one ``get`` to the next, when the writer did not have to wait, is what the previous item
        cost it in wall time (a CPU-starved writer included): the drain speed the lag policy predicts with."""
        if waited or not self._last_get:
            self._acc_bytes, self._acc_seconds = 0, 0.0
        else:
            self._acc_bytes += self._last_bytes
            self._acc_seconds += now - self._last_get
            if self._acc_bytes >= SPEED_SAMPLE_BYTES:
                sample = self._acc_seconds / self._acc_bytes
                self.seconds_per_byte = 0.7 * self.seconds_per_byte + 0.3 * sample
                self._acc_bytes, self._acc_seconds = 0, 0.0

    def _oldest_ns(self) -> int:
        return self._items[0].recv_ns

    def _add(self, n: int) -> None:
        st = self.stats
        st.queued_bytes += n
        st.peak_bytes = max(st.peak_bytes, st.queued_bytes)

    def get(self, timeout: float | None = None) -> RawSample | ShedMarker | None:
        """The oldest item, or None on timeout or once closed and empty."""
        with self._cond:
            waited = not self._items
            if not self._cond.wait_for(lambda: self._closed or self._items, timeout):
                return None
            if not self._items:
                return None
            item = self._items.popleft()
            size = MARKER_BYTES if isinstance(item, ShedMarker) else len(item.payload)
            self.stats.queued_bytes -= size
            now = time.monotonic()
            self._measure(now, waited)
            self._last_get, self._last_bytes = now, size
            return item

    def lag(self) -> float:
        """Seconds the oldest queued item has waited (0 when empty)."""
        with self._cond:
            return (time.time_ns() - self._oldest_ns()) / 1e9 if self._items else 0.0

    def __len__(self) -> int:
        return len(self._items)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
