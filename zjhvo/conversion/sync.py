"""Group the camera messages of one frame by stamp, streaming, with a bounded reorder window.

A frame is the set of one message per camera whose stamps lie within ``tolerance_ns`` of the first
message seen for it. A group is closed once the newest stamp seen is ``reorder_window_ns`` past
it; it becomes a frame if every camera is present and every image passed its check, and is
counted as dropped (by reason) otherwise. Messages for a group that was already closed are
counted as ``late``. Frames come out in increasing stamp order.
"""

from __future__ import annotations

import bisect
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field


@dataclass(slots=True)
class CameraMsg:
    cam: str
    stamp_ns: int
    log_ns: int
    data: bytes
    bad: str | None = None  # reason the image failed its check


@dataclass(slots=True)
class Frame:
    stamp_ns: int  # the reference camera's stamp
    log_ns: int
    msgs: dict[str, CameraMsg]

    @property
    def skew_ns(self) -> int:
        s = [m.stamp_ns for m in self.msgs.values()]
        return max(s) - min(s)


@dataclass(slots=True)
class _Group:
    anchor_ns: int
    msgs: dict[str, CameraMsg] = field(default_factory=dict)
    bad: str | None = None


class FrameSynchronizer:
    """Streaming synchroniser. Feed ``push``; collect frames from its return and from ``flush``."""

    def __init__(self, cameras: tuple[str, ...], tolerance_ns: int, reorder_window_ns: int) -> None:
        self.cameras = cameras
        self.tol = tolerance_ns
        self.window = reorder_window_ns
        self._anchors: list[int] = []
        self._groups: dict[int, _Group] = {}
        self._newest = -(2**62)
        self._closed_until = -(2**62)
        self._last_emitted = -(2**62)
        self.dropped: Counter[str] = Counter()  # frames dropped, by reason
        self.messages: Counter[str] = Counter()  # message-level events, by kind
        self.missing_by_camera: Counter[str] = Counter()

    @property
    def pending(self) -> int:
        return len(self._groups)

    def push(self, msg: CameraMsg) -> Iterator[Frame]:
        s = msg.stamp_ns
        if s <= self._closed_until + self.tol:
            self.messages["late"] += 1
            return iter(())
        if s < self._newest:
            self.messages["out_of_order"] += 1
        g = self._find(s)
        if g is None:
            g = _Group(s)
            bisect.insort(self._anchors, s)
            self._groups[s] = g
        if msg.cam in g.msgs:
            self.messages["duplicate"] += 1
        else:
            g.msgs[msg.cam] = msg
            if msg.bad and g.bad is None:
                g.bad = msg.bad
        self._newest = max(self._newest, s)
        return self._close(self._newest - self.window)

    def flush(self) -> Iterator[Frame]:
        return self._close(None)

    def _find(self, s: int) -> _Group | None:
        k = bisect.bisect_left(self._anchors, s - self.tol)
        best = None
        while k < len(self._anchors) and self._anchors[k] <= s + self.tol:
            a = self._anchors[k]
            if best is None or abs(a - s) < abs(best - s):
                best = a
            k += 1
        return None if best is None else self._groups[best]

    def _close(self, before_ns: int | None) -> Iterator[Frame]:
        out = []
        while self._anchors and (before_ns is None or self._anchors[0] < before_ns):
            a = self._anchors.pop(0)
            g = self._groups.pop(a)
            self._closed_until = max(self._closed_until, a)
            missing = [c for c in self.cameras if c not in g.msgs]
            if missing:
                self.dropped["incomplete"] += 1
                for c in missing:
                    self.missing_by_camera[c] += 1
                continue
            if g.bad:
                self.dropped[g.bad] += 1
                continue
            ref = g.msgs[self.cameras[0]]
            if ref.stamp_ns <= self._last_emitted:
                self.dropped["non_monotonic"] += 1
                continue
            self._last_emitted = ref.stamp_ns
            out.append(Frame(ref.stamp_ns, ref.log_ns, g.msgs))
        return iter(out)
