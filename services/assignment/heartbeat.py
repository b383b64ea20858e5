"""Which vehicles are present: a liveliness token *and* a state heard recently (pure: no bus, no threads).

Zenoh's liveliness alone is not enough: a hung vehicle (stopped process, tether cut without a close) keeps its
token until the session lease runs out (10 s by default), and any process may declare a token on another
vehicle's key. The vehicles publish their state at 10 Hz; a vehicle whose state has not been heard for
``timeout`` seconds is lost, whatever the tokens say. The service owns the clock and the deadline.
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class VehicleWatch:
    """Tokens and last-heard times per name; ``changes(now)`` says who came and went since the last call."""

    timeout: float = 1.0  # a vehicle not heard for longer than this is lost [s]
    tokens: set[str] = field(default_factory=set)
    heard_at: dict[str, float] = field(default_factory=dict)  # monotonic time of the last state [s]
    reported: set[str] = field(default_factory=set)  # the present set as last returned by changes()

    def token(self, name: str, up: bool) -> None:
        if up:
            self.tokens.add(name)
        else:
            self.tokens.discard(name)

    def heard(self, name: str, now: float) -> None:
        self.heard_at[name] = now

    def present(self, now: float) -> frozenset[str]:
        return frozenset(n for n in self.tokens if n in self.heard_at and now - self.heard_at[n] <= self.timeout)

    def silent_for(self, name: str, now: float) -> float | None:
        """Seconds since the name's last state, None if never heard."""
        t = self.heard_at.get(name)
        return None if t is None else now - t

    def changes(self, now: float) -> list[tuple[str, bool]]:
        """(name, present) for every name whose presence changed since the last call, sorted by name."""
        now_present = set(self.present(now))
        out = [(n, False) for n in sorted(self.reported - now_present)]
        out += [(n, True) for n in sorted(now_present - self.reported)]
        self.reported = now_present
        return out
