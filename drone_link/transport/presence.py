"""The other side's liveliness tokens: is it there now, and was it ever."""

from __future__ import annotations

import zenoh


class Presence:
    """Counts the other side's liveliness tokens (a restarted peer may briefly hold two)."""

    def __init__(self) -> None:
        self.tokens = 0
        self.seen = False

    def update(self, sample: zenoh.Sample) -> bool:
        """Apply a liveliness sample; True when it says a token appeared."""
        if sample.kind == zenoh.SampleKind.PUT:
            self.tokens += 1
            self.seen = True
            return True
        self.tokens = max(0, self.tokens - 1)
        return False

    @property
    def alive(self) -> bool:
        return self.tokens > 0

    @property
    def gone(self) -> bool:
        """Seen once, and no token now."""
        return self.seen and self.tokens == 0
