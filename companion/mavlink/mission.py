"""Mission download, as a ground station does it (https://mavlink.io/en/services/mission.html).

:class:`MissionDownload` is a pure state machine: :meth:`~MissionDownload.start` and
:meth:`~MissionDownload.tick` return the messages to send, :meth:`~MissionDownload.handle` takes
one received message and returns the answer.  MISSION_REQUEST_LIST -> MISSION_COUNT, then
MISSION_REQUEST_INT 0..count-1 -> MISSION_ITEM_INT, then our MISSION_ACK ACCEPTED.  Each request
is resent after ``timeout_s`` (list: 1.5 s, items: 0.25 s, the protocol's recommendations) up
to ``retries`` times; then the download fails (``failed`` names why) and is idle again.  An
item with another seq than the one asked for is dropped and the request resent; a MISSION_ACK
with an error from the vehicle ends the download.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

from companion.mavlink.messages import (
    MAV,
    Message,
    MissionAck,
    MissionCount,
    MissionItemInt,
    MissionRequestInt,
    MissionRequestList,
)

__all__ = ["DownloadState", "MissionDownload", "is_nav_command"]

_MISSION = MAV.MAV_MISSION_TYPE_MISSION


def is_nav_command(command: int) -> bool:
    """``AP_Mission::is_nav_cmd``: a navigation command (id <= MAV_CMD_NAV_LAST), not a "do"
    or condition command, which a mission runs on its way to the next navigation item."""
    return command <= MAV.MAV_CMD_NAV_LAST


class DownloadState(enum.Enum):
    IDLE = "idle"
    LIST = "waiting for MISSION_COUNT"
    ITEMS = "waiting for items"
    DONE = "done"
    FAILED = "failed"


@dataclass(frozen=True)
class _Timing:
    list_timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    retries: int = 5


class MissionDownload:
    """Download the mission of ``(target_system, target_component)``; see the module doc."""

    def __init__(
        self,
        *,
        target_system: int,
        target_component: int,
        list_timeout_s: float = 1.5,
        item_timeout_s: float = 0.25,
        retries: int = 5,
    ) -> None:
        self.target = (target_system, target_component)
        self.timing = _Timing(list_timeout_s, item_timeout_s, retries)
        self.state = DownloadState.IDLE
        self.items: list[MissionItemInt] = []
        self.count = 0
        self.failed: str | None = None
        self._sent_s = 0.0
        self._tries = 0

    @property
    def busy(self) -> bool:
        return self.state in (DownloadState.LIST, DownloadState.ITEMS)

    def start(self, now_s: float) -> list[Message]:
        """Begin (or restart) a download."""
        self.state = DownloadState.LIST
        self.items, self.count, self.failed = [], 0, None
        self._tries = 0
        return self._send(now_s)

    def tick(self, now_s: float) -> list[Message]:
        """Resend the pending request when its timeout passed; fail after ``retries``."""
        if not self.busy:
            return []
        timeout = (
            self.timing.list_timeout_s
            if self.state is DownloadState.LIST
            else self.timing.item_timeout_s
        )
        if now_s - self._sent_s < timeout:
            return []
        if self._tries >= self.timing.retries:
            what = (
                "MISSION_COUNT" if self.state is DownloadState.LIST else f"item {len(self.items)}"
            )
            self.state = DownloadState.FAILED
            self.failed = f"no {what} after {self._tries} requests"
            return [MissionAck(*self.target, MAV.MAV_MISSION_OPERATION_CANCELLED, _MISSION)]
        return self._send(now_s)

    def handle(self, msg: Message, now_s: float) -> list[Message]:
        """One message from the vehicle; returns what to send next."""
        if not self.busy or getattr(msg, "mission_type", _MISSION) != _MISSION:
            return []
        if isinstance(msg, MissionAck) and msg.type != MAV.MAV_MISSION_ACCEPTED:
            self.state = DownloadState.FAILED
            self.failed = f"the vehicle answered MAV_MISSION_RESULT {msg.type}"
            return []
        if isinstance(msg, MissionCount) and self.state is DownloadState.LIST:
            self.count = msg.count
            self.state = DownloadState.ITEMS
            self._tries = 0
            if msg.count == 0:
                return self._done()
            return self._send(now_s)
        if isinstance(msg, MissionItemInt) and self.state is DownloadState.ITEMS:
            if msg.seq != len(self.items):
                return []  # out of sequence: dropped; the timeout asks again
            self.items.append(msg)
            self._tries = 0
            if len(self.items) == self.count:
                return self._done()
            return self._send(now_s)
        return []

    def _send(self, now_s: float) -> list[Message]:
        self._sent_s = now_s
        self._tries += 1
        if self.state is DownloadState.LIST:
            return [MissionRequestList(*self.target, _MISSION)]
        return [MissionRequestInt(*self.target, len(self.items), _MISSION)]

    def _done(self) -> list[Message]:
        self.state = DownloadState.DONE
        return [MissionAck(*self.target, MAV.MAV_MISSION_ACCEPTED, _MISSION)]
