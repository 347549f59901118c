"""The operator's controls on the live map: who gets them, and what a click sends.

A page shows controls only when its monitor joined with credentials (``--zenoh-user``)
that the planner lets control: the monitor asks the planner's control check
(:func:`planner.bus.monitor_side.may_control`), which access control lets an operator's
query through and drops a viewer's; nothing of that reaches the mission. Without
credentials, with a viewer's, or when no planner answers, the page is view only
(:class:`ControlAccess` says why) and the server refuses control requests (403).

What a click sends is what ``hazfleet control`` sends: the same request on the control
queryable, from the monitor's own Zenoh session, with ``who`` its Zenoh user
(:meth:`planner.bus.monitor_side.MonitorBus.send_control`); the planner journals it and
answers it as it does the command line's. ``recall_all`` is one ``recall`` per vehicle
of the mission, in the fleet's order.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

from planner.bus.errors import BusConfigError, BusError
from planner.bus.keys import check_name
from planner.bus.monitor_side import CONTROL_ACTIONS, MonitorBus
from planner.web.errors import ControlRequestError

log = logging.getLogger(__name__)

__all__ = ["PAGE_ACTIONS", "ControlAccess", "ControlRequest", "send_from_page"]

#: what the page's buttons ask for: the control actions and recall_all
PAGE_ACTIONS = (*CONTROL_ACTIONS, "recall_all")


@dataclass(frozen=True)
class ControlAccess:
    """Whether the page offers controls, as whom, and (view only) why not."""

    enabled: bool
    user: str | None
    note: str

    @classmethod
    def view_only(cls, user: str | None, note: str) -> ControlAccess:
        return cls(False, user, note)

    def to_view(self) -> dict[str, Any]:
        return {"enabled": self.enabled, "user": self.user, "note": self.note}


def access_from_check(user: str | None, allowed: bool | None) -> ControlAccess:
    """The page's access from the monitor's credentials and the planner's check
    (``allowed`` None: not asked yet)."""
    if user is None:
        return ControlAccess.view_only(None, "view only: this monitor joined without "
                                       "credentials (controls need an operator's "
                                       "--zenoh-user and --zenoh-password-file)")
    if allowed is None:
        return ControlAccess.view_only(user, f"view only until the planner confirms that "
                                       f"user {user!r} may control")
    if not allowed:
        return ControlAccess.view_only(user, f"view only: user {user!r} may not control "
                                       "this mission (a viewer), or its planner takes no "
                                       "control")
    return ControlAccess(True, user, f"operator: {user}")


@dataclass(frozen=True)
class ControlRequest:
    """One click's request: an action of :data:`PAGE_ACTIONS` and its vehicle."""

    action: str
    vehicle: str | None = None

    @classmethod
    def from_body(cls, body: Any) -> ControlRequest:
        """Validate the page's JSON body ``{"action", "vehicle"}`` (one-line errors)."""
        if not isinstance(body, dict):
            raise ControlRequestError("a control request is a JSON object "
                                      '{"action": ..., "vehicle": ...}')
        unknown = sorted(set(body) - {"action", "vehicle"})
        if unknown:
            raise ControlRequestError(f"unknown field(s) {', '.join(map(repr, unknown))}")
        action, vehicle = body.get("action"), body.get("vehicle")
        if action not in PAGE_ACTIONS:
            raise ControlRequestError(f"unknown action {action!r} ({', '.join(PAGE_ACTIONS)})")
        if vehicle is not None:
            try:
                check_name(vehicle, "vehicle name")
            except BusConfigError as error:
                raise ControlRequestError(str(error)) from None
        if action == "recall" and vehicle is None:
            raise ControlRequestError("recall needs a vehicle")
        if action in ("pause", "abort", "recall_all") and vehicle is not None:
            raise ControlRequestError(f"{action} takes no vehicle")
        return cls(action, vehicle)


async def send_from_page(bus: MonitorBus, request: ControlRequest, *, vehicles: list[str],
                         who: str, timeout_s: float = 5.0) -> dict[str, Any]:
    """Send ``request`` on ``bus`` as ``hazfleet control`` would; the page's answer:
    ``{"action", "vehicle", "accepted", "reason", "acks"}`` (``acks``: the planner's
    acknowledgements, one per request sent; ``accepted`` when every one was)."""
    asks = ([("recall", name) for name in vehicles] if request.action == "recall_all"
            else [(request.action, request.vehicle)])
    acks: list[dict[str, Any]] = []
    reason = ""
    for action, vehicle in asks:
        try:
            ack = await bus.send_control(action, vehicle, who=who, timeout_s=timeout_s)
        except (BusError, TimeoutError) as error:
            reason = str(error) or "no answer from the planner"
            break
        acks.append(ack)
    if not asks:
        reason = "the mission has no vehicles yet"
    refused = [a for a in acks if not a.get("accepted")]
    if not reason and refused:
        reason = "; ".join(
            f"{a.get('action', '')}{' ' + a['vehicle'] if a.get('vehicle') else ''}: "
            f"{a.get('reason', '')}" for a in refused)
    answer = {"action": request.action, "vehicle": request.vehicle,
              "accepted": not reason and len(acks) == len(asks), "reason": reason,
              "acks": acks}
    log.info("control from the page: %s%s by %s: %s", request.action,
             f" {request.vehicle}" if request.vehicle else "", who,
             "accepted" if answer["accepted"] else f"not accepted ({reason})")
    return answer
