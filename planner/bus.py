"""The hazfleet Zenoh bus: session config, key space, the planner's and the monitors' sides.

The planner service opens a :class:`PlannerBus` (a Zenoh *peer* listening on
``tcp/127.0.0.1:7447`` by default) and publishes the mission's state on the
key space of ``docs/bus.md``; a ``hazfleet monitor`` opens a
:class:`MonitorBus` (a Zenoh *client* connecting to the planner), subscribes
to everything under ``hazfleet/<mission>/``, asks the snapshot queryable for
the current state once on join, and follows liveliness tokens. No router is
needed (see ``../shared/notes/ZENOH.md``).

The code lives in one module per role; this module re-exports them all, so
``from planner.bus import ...`` keeps working:

* :mod:`planner.bus_errors`: the bus's errors;
* :mod:`planner.bus_keys`: the key space (:class:`KeySpace`), the one place key
  patterns come from;
* :mod:`planner.bus_config`: :class:`BusConfig`, users and access control
  (:class:`BusAuth`, :func:`access_control`), TLS, opening sessions, the
  command-line options;
* :mod:`planner.bus_planner`: the planner's publisher (:class:`PlannerBus`);
* :mod:`planner.bus_monitor`: the monitors' side (:class:`MonitorBus`, what it
  yields, discovery, :func:`send_control`).

Both sides keep a mission's state with the one pure reducer,
:class:`planner.mission_state.MissionState`.

Who may connect (docs/bus.md, "Authentication and access control"): a planner
given a users file (:class:`BusAuth`) lets in only those users (Zenoh
user/password) and, by Zenoh access control, lets viewers read and operators also
send control requests (:meth:`PlannerBus.serve_control`, :func:`send_control`).
Without one it listens on loopback only (:class:`BusConfig` refuses anything else
unless ``insecure``).

Threading: Zenoh runs callbacks on its own threads. :class:`PlannerBus` keeps
its snapshot behind a lock; :class:`MonitorBus` hands every sample to its
asyncio loop with ``loop.call_soon_threadsafe`` and never calls Zenoh from a
callback.

Close every session: an unclosed session with callback subscribers hangs the
interpreter at exit. Both classes are context managers and ``close()`` is
idempotent.
"""

from __future__ import annotations

import zenoh  # noqa: F401  (tests patch planner.bus.zenoh.open)

from planner.bus_config import (
    DEFAULT_ENDPOINT,
    DEFAULT_PORT,
    LOCAL_VIEWER,
    PASSWORD_ENV,
    ROLES,
    BusAuth,
    BusConfig,
    BusRole,
    BusTls,
    BusUser,
    Credentials,
    Mode,
    access_control,
    add_zenoh_arguments,
    bus_config_from_args,
    check_endpoint,
    check_user,
    credentials_from_args,
    endpoint_host,
    free_local_endpoint,
    is_loopback_endpoint,
    open_session,
    open_zenoh,
    read_password_file,
    tls_from_args,
    zenoh_config,
)
from planner.bus_errors import (
    BusAuthError,
    BusClosedError,
    BusConfigError,
    BusConnectError,
    BusError,
    BusMessageError,
    BusRefusedError,
)
from planner.bus_keys import PLANNERS, KeySpace, Role, Topic, check_name
from planner.bus_monitor import (
    CONTROL_ACTIONS,
    BusUpdate,
    LivelinessUpdate,
    MessageUpdate,
    MonitorBus,
    MonitorStats,
    RejectedUpdate,
    SnapshotDone,
    decode_sample,
    discover_missions,
    send_control,
)
from planner.bus_planner import PlannerBus

__all__ = [
    "CONTROL_ACTIONS", "send_control",
    "LOCAL_VIEWER", "PASSWORD_ENV", "ROLES", "BusAuth", "BusAuthError", "BusRefusedError",
    "BusTls", "BusUser", "Credentials", "access_control", "check_user", "credentials_from_args",
    "endpoint_host", "is_loopback_endpoint", "open_zenoh", "read_password_file",
    "tls_from_args",
    "DEFAULT_ENDPOINT", "DEFAULT_PORT", "BusClosedError", "BusConfig", "BusConfigError",
    "BusConnectError", "BusError", "BusMessageError", "BusUpdate", "KeySpace",
    "LivelinessUpdate", "MessageUpdate", "MonitorBus", "MonitorStats", "PlannerBus",
    "RejectedUpdate", "SnapshotDone", "add_zenoh_arguments", "bus_config_from_args",
    "check_endpoint", "check_name", "decode_sample", "discover_missions", "free_local_endpoint",
    "open_session", "zenoh_config",
    "BusRole", "Mode", "PLANNERS", "Role", "Topic",
]
