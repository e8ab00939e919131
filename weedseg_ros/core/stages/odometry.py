"""A stage's odometry: its history settings, its intake and the one queue of inputs waiting for it.

Stages that need the pose at an input's stamp (the scan integrator at the scan stamp, the colouriser at the
image stamp) take odometry through :class:`OdometryInput` into a :class:`~weedseg_ros.core.odometry.PoseHistory`
and hold the inputs newer than the odometry in an :class:`OdometryWait`.
"""

from __future__ import annotations

import dataclasses
from collections import deque
from typing import Any, Callable, Iterator

import numpy as np

from weedseg_ros.core.clock import same_timeline
from weedseg_ros.core.config import param, validate
from weedseg_ros.core.odometry import REASON_EMPTY, PoseAddResult, PoseHistory
from weedseg_ros.core.stages.reports import DropCallback, WarningCallback, drop_reason, pose_reason
from weedseg_ros.core.transforms import planar_transform, yaw_from_rotation
from weedseg_ros.errors import PoseUnavailableError, WeedsegError

__all__ = ["OdometryConfig", "OdometryInput", "OdometryWait"]


@dataclasses.dataclass(frozen=True)
class OdometryConfig:
    """The odometry history of a stage (parameters ``odometry.*``, passed to :class:`PoseHistory`)."""

    max_age: float = param(10.0, "how long odometry poses are kept [s]", min=0.1, max=3600.0, advanced=True)
    max_gap: float = param(0.5, "never interpolate between poses further apart than this [s] (0: no limit)", min=0.0, max=3600.0, advanced=True)
    max_extrapolation: float = param(0.0, "extrapolate this far beyond the newest/oldest pose [s]", min=0.0, max=1.0, advanced=True)
    jump_translation: float = param(0.5, "a step between two poses larger than this is reported as a jump [m] (0: off)", min=0.0, max=1000.0, advanced=True)
    jump_rotation: float = param(0.5, "a rotation step larger than this is reported as a jump [rad] (0: off)", min=0.0, max=7.0, advanced=True)

    def __post_init__(self) -> None:
        validate(self)

    def history(self) -> PoseHistory:
        """A new, empty :class:`PoseHistory` with these settings (stamps in int nanoseconds)."""
        return PoseHistory(
            max_age_ns=int(round(self.max_age * 1e9)),
            max_gap_ns=int(round(self.max_gap * 1e9)),
            max_extrapolation_ns=int(round(self.max_extrapolation * 1e9)),
            jump_translation=self.jump_translation,
            jump_rotation=self.jump_rotation,
        )



#: Odometry tilted more than this [rad] or off the datum by more than this [m] is reported as not planar.
_PLANAR_TILT, _PLANAR_Z = 1e-3, 0.01


class OdometryInput:
    """A stage's odometry intake: planar projection (reported once), then its :class:`PoseHistory`.

    Levelled scans are in base_footprint, so a 6-DoF odometry (an EKF fusing an IMU in 3-D mode) would tilt
    them a second time: only its x, y and yaw are used (``T_odom_footprint``), and the first tilted or lifted
    pose is reported (``odometry_not_planar``, once: it is a property of the odometry source, not of a
    message).  ``planar = False`` keeps full 6-DoF poses (the true-pose oracle of the error budget, which
    bypasses the ground correction).  A glitched stamp the history reveals is counted as a drop; a step
    beyond ``odometry.jump_translation`` / ``jump_rotation`` is reported (``odometry_jump``) by every stage.
    """

    def __init__(self, history: PoseHistory, on_drop: DropCallback, on_warning: WarningCallback) -> None:
        self.history = history
        self.on_drop = on_drop
        self.on_warning = on_warning
        self.planar = True
        self.reported_not_planar = False

    def add(self, stamp_ns: int, T_odom_base: np.ndarray) -> PoseAddResult:
        T = np.asarray(T_odom_base, dtype=np.float64)
        if self.planar:
            tilt = float(np.arccos(np.clip(T[2, 2], -1.0, 1.0)))
            if (tilt > _PLANAR_TILT or abs(float(T[2, 3])) > _PLANAR_Z) and not self.reported_not_planar:
                self.reported_not_planar = True
                self.on_warning("odometry_not_planar",
                                f"odometry {stamp_ns} is tilted {np.degrees(tilt):.2f} deg / z {T[2, 3]:.3f} m: using "
                                "x, y, yaw only (roll, pitch and z come from the pose corrector); reported once")
            T = planar_transform(T[0, 3], T[1, 3], float(yaw_from_rotation(T[:3, :3])))
        result = self.history.add(stamp_ns, T)
        if result.glitch_discarded_ns is not None:
            self.on_drop("odometry_stamp_glitch",
                         f"odometry {result.glitch_discarded_ns} lay far after its neighbours (clock fault): removed")
        if result.odometry_jump:
            self.on_warning("odometry_jump", f"odometry jump of {result.step_translation:.2f} m / {result.step_rotation:.2f} rad")
        return result


def _can_wait(err: PoseUnavailableError) -> bool:
    """Odometry may still arrive for this stamp (newer than the history, or no odometry yet)."""
    return bool(getattr(err, "retry_later", False)) or getattr(err, "reason", "") == REASON_EMPTY


class OdometryWait:
    """The inputs of one stage that wait for odometry newer than their stamp, oldest first.

    ``size`` inputs may wait (at least one is held while it is tried; 0: none waits for odometry);
    ``max_wait_ns`` (optional): an input is dropped once one this much newer was queued.  Each item is
    described in drops as ``"<what> <label_of(item)>"``; ``stamp_of(item)`` is the stamp its pose is wanted at.
    Drops: ``odometry_wait_overflow``, ``odometry_wait_timeout``, ``clock_jumped`` (:meth:`keep_timeline`), and
    by reason those :meth:`process` gives up on.  Iterating yields the waiting items.  With ``history`` an item
    is not tried while ``history.awaits(needed_of(item))`` (``needed_of`` defaults to ``stamp_of``: the newest
    stamp its processing needs a pose at): the head then waits without the cost of a failing attempt.
    """

    def __init__(self, size: int, what: str, on_drop: DropCallback, *, stamp_of: Callable[[Any], int],
                 label_of: Callable[[Any], int] | None = None, max_wait_ns: int | None = None,
                 pose_context: str = "", history: PoseHistory | None = None,
                 needed_of: Callable[[Any], int] | None = None) -> None:
        self.size = int(size)
        self.what = what
        self.on_drop = on_drop
        self.stamp_of = stamp_of
        self.label_of = stamp_of if label_of is None else label_of
        self.max_wait_ns = max_wait_ns
        self.pose_context = pose_context
        self.history = history
        self.needed_of = stamp_of if needed_of is None else needed_of
        self._items: deque[Any] = deque()

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[Any]:
        return iter(self._items)

    def describe(self, item: Any) -> str:
        return f"{self.what} {self.label_of(item)}"

    def push(self, item: Any) -> None:
        """Queue ``item`` (the newest); drop what waited longer than ``max_wait_ns`` or beyond ``size``."""
        self._items.append(item)
        if self.max_wait_ns is not None:
            newest = self.stamp_of(item)
            while self._items and newest - self.stamp_of(self._items[0]) > self.max_wait_ns:
                self.on_drop("odometry_wait_timeout",
                             f"{self.describe(self._items.popleft())} waited {self.max_wait_ns / 1e9} s for odometry")
        while len(self._items) > max(self.size, 1):
            self.on_drop("odometry_wait_overflow", f"{self.describe(self._items.popleft())} dropped: more than "
                         f"{self.size} {self.what}s wait for odometry")

    def process(self, process: Callable[[Any], Any]) -> list:
        """Results of ``process`` on the queued items, in order, until one must keep waiting for odometry.

        The head stays queued (and the rest behind it) while odometry may still arrive for it and waiting is
        allowed; an item whose pose will never come, or that fails otherwise, is dropped and counted by reason.
        """
        waiting = self._items
        results = []
        while waiting:
            queued = waiting[0]
            if self.size > 0 and self.history is not None and self.history.awaits(self.needed_of(queued)):
                break
            try:
                result = process(queued)
            except PoseUnavailableError as err:
                if _can_wait(err) and self.size > 0:
                    break
                waiting.popleft()
                self.on_drop(pose_reason(err), f"{self.describe(queued)}: {self.pose_context}{err}")
                continue
            except WeedsegError as err:
                waiting.popleft()
                self.on_drop(drop_reason(err), f"{self.describe(queued)}: {err}")
                continue
            except Exception:
                waiting.popleft()  # a bug: the caller reports it once; the items behind must not stall on it
                raise
            waiting.popleft()
            results.append(result)
        return results

    def keep_timeline(self, new_timeline_ns: int) -> None:
        """After a clock jump to ``new_timeline_ns``, drop the queued items of the old timeline, each counted; those
        of the new one (:func:`~weedseg_ros.core.clock.same_timeline`: they may have arrived first) stay."""
        kept = deque()
        for item in self._items:
            if same_timeline(new_timeline_ns, self.stamp_of(item)):
                kept.append(item)
            else:
                self.on_drop("clock_jumped", f"{self.describe(item)} waiting for odometry discarded after a clock jump")
        self._items = kept
