"""Link health: up while valid frames keep arriving."""

from __future__ import annotations

#: The Frontnet app holds position when no pose arrived for 750 ms (docs/reference.md §5).
DEFAULT_LINK_TIMEOUT_NS = 750_000_000


class LinkHealth:
    """A link is down until its first valid frame, up after each valid frame, and down
    again once ``timeout_ns`` pass without one."""

    def __init__(self, timeout_ns: int = DEFAULT_LINK_TIMEOUT_NS) -> None:
        if timeout_ns <= 0:
            raise ValueError(f"link timeout must be positive, got {timeout_ns} ns")
        self.timeout_ns = timeout_ns
        self.last_frame_ns: int | None = None

    def frame_received(self, now_ns: int) -> None:
        self.last_frame_ns = now_ns

    def is_up(self, now_ns: int) -> bool:
        return self.last_frame_ns is not None and now_ns - self.last_frame_ns < self.timeout_ns
