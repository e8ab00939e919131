"""The clock-jump rule every stage shares: when a stream's stamps belong to another timeline.

A stamp more than :data:`CLOCK_JUMP_NS` older than the newest of its stream is a jump back (a bag played in a
loop, a simulator reset); smaller steps back are disorder, refused by the stages.  A stamp more than
:data:`CLOCK_JUMP_AHEAD_NS` newer than the newest is a jump ahead (a stream stamped on another clock: garbage
at stamps near zero, then the real drive; a driver switching from boot time to wall time).  One stamp cannot
tell a jump ahead from a long pause, so the forward threshold is longer than any state a stage keeps between
two messages is useful for (odometry ``max_age`` 10 s, sync queues, the ground tracker): after a silence that
long, starting afresh loses nothing.  Either jump resets the state of the stage that sees it.

Every stamped input of a stage goes through one :class:`StreamClock` and gets the same outcome: a jump either
way is returned (the stage resets what belongs to the old timeline and reports ``clock_jump``); a smaller step
back is refused (:class:`~weedseg_ros.errors.InputRejected` ``out_of_order``), and so is a repeated stamp unless
the stream may repeat one (an IMU batch, a replaced ground correction).

Odometry is the exception that keeps its own confirmation (:class:`~weedseg_ros.core.odometry.PoseHistory`):
a lone far-future sample between normal ones is a glitch of one stamp, removed; the jump counts once the next
sample follows it.  When a stage restarts on a jump of another input, it keeps only the odometry of the new
timeline (:func:`same_timeline`): samples within :data:`CLOCK_JUMP_NS` of the stamp that jumped, which may
have arrived first.
"""

from __future__ import annotations

from weedseg_ros.errors import InputRejected

__all__ = ["CLOCK_JUMP_NS", "CLOCK_JUMP_AHEAD_NS", "BACK", "AHEAD", "clock_jump", "same_timeline", "StreamClock"]

#: A stamp this much older than the newest one seen is a clock jump back, not disorder.
CLOCK_JUMP_NS = 1_000_000_000
#: A stamp this much newer than the newest one seen is a clock jump ahead (see the module docstring).
CLOCK_JUMP_AHEAD_NS = 60_000_000_000

BACK, AHEAD = "back", "ahead"


def clock_jump(newest_ns: int | None, stamp_ns: int) -> str | None:
    """:data:`BACK`, :data:`AHEAD` or None: how ``stamp_ns`` relates to a stream whose newest stamp is ``newest_ns``."""
    if newest_ns is None:
        return None
    if newest_ns - stamp_ns > CLOCK_JUMP_NS:
        return BACK
    if stamp_ns - newest_ns > CLOCK_JUMP_AHEAD_NS:
        return AHEAD
    return None


def same_timeline(reference_ns: int, stamp_ns: int) -> bool:
    """Whether ``stamp_ns`` is within :data:`CLOCK_JUMP_NS` of ``reference_ns`` (a stamp that just jumped):
    what a stage keeps of an input that may have reached the new timeline first."""
    return abs(int(stamp_ns) - int(reference_ns)) <= CLOCK_JUMP_NS


class StreamClock:
    """The newest stamp of one input stream and the one rule for the next (see the module docstring).

    ``what`` names the stream in the refusal (``"scan"``, ``"IMU"``); ``repeats``: a stamp equal to the newest
    is admitted (else refused like an older one).
    """

    def __init__(self, what: str = "input", *, repeats: bool = False) -> None:
        self.what = what
        self.repeats = repeats
        self.newest_ns: int | None = None

    def jump(self, stamp_ns: int) -> str | None:
        """How ``stamp_ns`` relates to the stream (nothing is recorded)."""
        return clock_jump(self.newest_ns, stamp_ns)

    def admit(self, stamp_ns: int) -> str | None:
        """The jump ``stamp_ns`` makes (:data:`BACK`, :data:`AHEAD`, None); :class:`InputRejected`
        (``out_of_order``) for a smaller step back or a repeat the stream does not allow.  Nothing is recorded:
        :meth:`observe` the stamp once its input was used."""
        jump = self.jump(stamp_ns)
        newest = self.newest_ns
        if jump is None and newest is not None and (stamp_ns < newest or (stamp_ns == newest and not self.repeats)):
            raise InputRejected("out_of_order", f"{self.what} stamp {stamp_ns} is not newer than the previous {newest}")
        return jump

    def observe(self, stamp_ns: int) -> str | None:
        """Record ``stamp_ns``; the jump it made (after a jump the stream's newest stamp is ``stamp_ns``)."""
        jump = self.jump(stamp_ns)
        if jump is not None or self.newest_ns is None:
            self.newest_ns = int(stamp_ns)
        else:
            self.newest_ns = max(self.newest_ns, int(stamp_ns))
        return jump

    def reset(self) -> None:
        self.newest_ns = None
