"""The MAVLink mission protocol, pure and I/O-free: the public face of :mod:`fleet_link.mission`.

Modelled on h11 and aioquic: every machine takes ``now`` (float seconds) as an
argument, never reads a clock, never sleeps, never does I/O, and exposes its
next timer. Messages in and out are pymavlink objects
(``pymavlink.dialects.v20.common``); the link layer packs outgoing ones with
its own srcSystem/srcComponent and feeds decoded incoming ones.

Ground side (one machine per transfer)::

    MissionUpload(target_system, target_component, items, *, mission_type=0,
                  timeouts=Timeouts(), gcs_system=None, gcs_component=None)
    MissionDownload(target_system, target_component, *, mission_type=0, timeouts=..., ...)
    MissionClear(target_system, target_component, *, mission_type=0, timeouts=..., ...)

      .start(now)                   queue the first message (once)
      .receive(msg, now)            feed a decoded message; never raises
      .handle_timer(now)            call when now >= next_timer(); never raises
      .next_timer() -> float | None
      .drain() -> list              outgoing pymavlink messages, in order
      .cancel(now)                  give up (sends ACK OPERATION_CANCELLED mid-transfer)
      .done: bool
      .result: MissionResult | None  (ok, ack, error, retries, items, stage)
      .stage                        UploadStage / DownloadStage / ClearStage (a StrEnum:
                                    ``up.stage == "count"``); DONE, FAILED, CANCELLED at the end
      .timers() -> dict             the named timers (``resend_at``, upload: ``hold_until``)
      .ignored: Counter             messages not for the transfer, by reason

    An upload reports ok only on the vehicle's MISSION_ACK ACCEPTED after *every*
    item has been sent at least once (a request for the last item alone is not enough).

Vehicle side (one per vehicle; PX4 or ArduPilot behaviour from a Flavor)::

    VehicleMissionServer(system_id, component_id, flavor, *, home=None, capacity=None)
      .receive / .handle_timer / .next_timer / .drain   as above (never raise)
      .items(mission_type=0) -> tuple[MissionItem, ...]  the active stored mission
      .changes (counter), .on_mission_changed (callback f(mission_type)),
      .set_current(seq), .current, .set_home(lat, lon, alt), .load(items), .busy, .events
      .stage (VehicleStage IDLE / RECEIVING), .timers() (``request_at``, ``abandon_at``),
      .capacity (largest MISSION_COUNT taken; beyond it NO_SPACE), .ignored (Counter of
      refused/ignored messages by reason: ``no_space``, ``item_without_upload``,
      ``wrong_seq``, ``wrong_mission_type``, ``not_the_uploader``, ``busy``, ``not_for_us``...)

State tables: every machine (these, and :class:`fleet_link.commands.CommandTransaction`)
derives from :class:`fleet_link.mission.machine.GroundMachine` /
:class:`~fleet_link.mission.machine.ProtocolMachine`: its stages are an enum, its
legal moves a ``TRANSITIONS`` dict (``UPLOAD_TRANSITIONS`` in :mod:`fleet_link.mission.upload`,
``DOWNLOAD_TRANSITIONS``, ``CLEAR_TRANSITIONS`` in :mod:`fleet_link.mission.ground`, ``VEHICLE_TRANSITIONS`` in
:mod:`fleet_link.mission.vehicle`, ``COMMAND_TRANSITIONS`` in :mod:`fleet_link.commands`),
and every stage change goes through one ``_move`` that raises
:class:`~fleet_link.errors.ProtocolStateError` on an illegal move -- which
``receive``/``handle_timer`` turn into a failed result (ground) or an abandoned
upload (vehicle), never an exception.

Data: :class:`MissionItem` (frozen; MISSION_ITEM_INT terms; ``to_int_message``,
``to_float_message``, ``from_message``, ``same_as``), :class:`Timeouts`
(1.5 s message, 0.25 s item, 5 retries), :class:`MissionResult`, and
:func:`missions_equal` for download-and-compare verification. Firmware
shaping (ArduPilot's home at seq 0, PX4's MAV_FRAME_MISSION for DO_*/RTL) is
in :mod:`fleet_link.firmware`: ``flavor.prepare_upload(items, home)`` before an
upload, ``flavor.strip_download(items)`` after a download.

Verification recipe::

    shaped = flavor.prepare_upload(user_items, home)
    up = MissionUpload(sysid, 1, shaped)           # ... drive to done
    down = MissionDownload(sysid, 1)               # ... drive to done
    ok = missions_equal(user_items, flavor.strip_download(down.result.items))
"""

from fleet_link.mission import (
    MissionClear,
    MissionDownload,
    MissionItem,
    MissionResult,
    MissionUpload,
    Timeouts,
    VehicleMissionServer,
    ack_name,
    missions_equal,
    normalize_frame,
    renumber,
)

__all__ = [
    "MissionClear",
    "MissionDownload",
    "MissionItem",
    "MissionResult",
    "MissionUpload",
    "Timeouts",
    "VehicleMissionServer",
    "ack_name",
    "missions_equal",
    "normalize_frame",
    "renumber",
]
