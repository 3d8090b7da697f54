"""The frame rates mocaplab takes, from any tracker, file or command line."""

from __future__ import annotations

MIN_RATE_HZ = 0.1          # a frame each 10 s: slower is no motion capture
MAX_RATE_HZ = 100_000.0    # above any tracker or high-speed camera a lab records with


def rate_problem(rate_hz: object) -> str | None:
    """Why ``rate_hz`` is no frame rate mocaplab takes (``None`` when it is one): a finite number
    from :data:`MIN_RATE_HZ` to :data:`MAX_RATE_HZ` (a file's ``1e30`` or ``1e-30`` is refused
    where it is read, not met as a division by zero or a simulator that spins)."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)):
        return f"{rate_hz!r} is not a number"
    if not MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ:        # NaN fails this too
        return (f"{rate_hz:g} Hz is outside the frame rates mocaplab takes "
                f"({MIN_RATE_HZ:g} to {MAX_RATE_HZ:,.0f} Hz)")
    return None
