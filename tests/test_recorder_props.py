"""Property: whatever valid messages arrive (extreme integers included), the file holds them byte for byte and
passes the ``mcap`` package's own reader with CRC validation on."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from schemas import codec, topics
from schemas.ints import INT64_MAX, INT64_MIN
from schemas.messages import ErrorReport, Message, ServiceState, ServiceStatus
from services import bus, mcapfile
from services.recorder import COMPRESSIONS, McapSink, RecordOptions

u63 = st.one_of(st.sampled_from([0, 1, 2**32 - 1, 2**32, 2**62, INT64_MAX]), st.integers(0, INT64_MAX))
i64 = st.one_of(st.sampled_from([INT64_MIN, -1, 0, INT64_MAX]), st.integers(INT64_MIN, INT64_MAX))
names = st.text(st.characters(min_codepoint=97, max_codepoint=122), min_size=1, max_size=8)

statuses = st.builds(
    ServiceStatus,
    stamp=u63,
    seq=u63,
    service=names,
    state=st.sampled_from(list(ServiceState)),
    uptime=st.floats(0, 1e9, allow_nan=False, allow_infinity=False),
    counters=st.dictionaries(st.text(max_size=12), i64, max_size=5),
    last_error=st.text(max_size=60),
    detail=st.text(max_size=60),
)
errors = st.builds(
    ErrorReport, stamp=u63, seq=u63, service=names, key=st.text(max_size=30), kind=names, detail=st.text(max_size=80)
)


@pytest.mark.slow
@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    messages=st.lists(st.one_of(statuses, errors), min_size=1, max_size=40),
    compression=st.sampled_from(sorted(COMPRESSIONS)),
    chunk_size=st.sampled_from([200, 5_000, 4_000_000]),
    recv0=st.integers(0, 2**63),
)
def test_random_valid_messages_read_back_byte_exact_with_crcs_checked(
    messages: list[Message], compression: str, chunk_size: int, recv0: int
) -> None:
    sent = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "p.mcap"
        sink = McapSink(RecordOptions(out=out, viz=False, compression=compression, chunk_size=chunk_size), "p")
        for i, m in enumerate(messages):
            key = (
                topics.STATUS.key("p", service=m.service)
                if isinstance(m, ServiceStatus)
                else topics.ERROR.key("p", service=m.service)
            )
            data = codec.encode(m)
            sent.append((key, data, recv0 + i, m))
            sink.write(bus.RawSample(key, data, codec.encoding_of(m), recv0 + i, None))
        sink.close()
        with open(out, "rb") as f:
            got = list(make_reader(f, validate_crcs=True).iter_messages(log_time_order=False))
        assert [(c.topic, msg.data, msg.log_time) for _, c, msg in got] == [(k, d, t) for k, d, t, _ in sent]
        assert [(msg.publish_time, msg.sequence) for _, _, msg in got] == [(m.stamp, m.seq % 2**32) for *_, m in sent]
        assert [s.name for s, _, _ in got] == [type(m).__name__ for *_, m in sent]
        ours = list(mcapfile.read_messages(out))
        assert [(r.topic, r.data) for r in ours] == [(k, d) for k, d, _, _ in sent]
        assert not any(r.rejected for r in ours)
        assert mcapfile.info(out)["messages"] == len(sent)
