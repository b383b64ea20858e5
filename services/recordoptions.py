"""What a recording may be asked for, with the defaults: the options of ``twingrasp record`` and of the recorder.

Apart from the recorder so that ``twingrasp record --help`` shows them without loading the bus or the messages.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

COMPRESSION_NAMES = ("none", "lz4", "zstd")  # MCAP chunk compressions
DEFAULT_COMPRESSION = "none"  # benchmarks/RESULTS.md: lz4 saves ~7% on clouds at half the speed
DEFAULT_BUDGET = 512 * 2**20  # bytes
DEFAULT_MAX_LAG = 0.3  # seconds


@dataclass(frozen=True)
class RecordOptions:
    out: Path
    key_exprs: tuple[str, ...] = ()  # default: everything under the prefix
    compression: str = DEFAULT_COMPRESSION
    chunk_size: int = 4 * 1024 * 1024
    flush_period: float = 0.25  # seconds between closing the open chunk (what a kill -9 can lose)
    memory_budget: int = DEFAULT_BUDGET  # bytes: queued samples plus the file's write-behind buffer
    max_lag: float = DEFAULT_MAX_LAG  # seconds the writer may fall behind before camera frames are shed
    overwrite: bool = False  # replace an existing file (otherwise: RecorderError)
    split_size: int | None = None  # bytes
    split_duration: float | None = None  # seconds
    metadata: tuple[tuple[str, str], ...] = ()  # extra mission metadata, e.g. (("mission", "clean"),)
    viz: bool = True  # also write Foxglove views (services.viz) on <prefix>/viz/... channels
    viz_rate: float = 5.0  # at most this many views a second per source key (plans: every one); 0: all
