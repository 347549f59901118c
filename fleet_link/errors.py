"""The error hierarchy of :mod:`fleet_link`.

Every exception fleet_link raises on purpose derives from :class:`FleetLinkError`,
so a caller can catch the whole package with one ``except``.

The protocol state machines (:mod:`fleet_link.mission`,
:mod:`fleet_link.commands`) never raise out of ``receive`` or ``handle_timer``:
a refusal or a timeout is a *result* (``result.ok is False``), not an exception.
They raise only for programming errors by their caller (bad arguments, calling
``start`` twice), and those errors are the classes below.

The link layer adds its own subclasses (``LinkError`` and friends) here.
"""

from __future__ import annotations

__all__ = [
    "FleetLinkError",
    "ProtocolError",
    "ProtocolStateError",
    "InvalidMissionError",
    "UnknownFirmwareError",
]


class FleetLinkError(Exception):
    """Base class of every error raised by fleet_link."""


class ProtocolError(FleetLinkError):
    """Base class of errors about the MAVLink protocol state machines."""


class ProtocolStateError(ProtocolError):
    """A state machine was driven out of order (e.g. ``start`` called twice)."""


class InvalidMissionError(ProtocolError, ValueError):
    """A mission (a sequence of items) is malformed: bad seq numbering, bad values."""


class UnknownFirmwareError(FleetLinkError, LookupError):
    """No firmware flavour is known for a HEARTBEAT.autopilot value."""


# --- link layer, files, geodesy, routes and readings (fleet_link.link, .registry,
# .mission_files, .geo, .routes, .readings, .client). Appended by the link/files
# author; every class derives from FleetLinkError. ---------------------------


class LinkError(FleetLinkError):
    """A problem with a MAVLink link (socket, connection string, peers)."""


class ConnectionStringError(LinkError, ValueError):
    """A connection string is not of the form ``udpin:HOST:PORT`` / ``udpout:HOST:PORT``."""


class InvalidSystemIdError(LinkError, ValueError):
    """A MAVLink system id outside 1..255 (or a component id outside 0..255)."""


class LinkClosedError(LinkError):
    """An operation was attempted on a closed link."""


class VehicleNotFoundError(LinkError):
    """No heartbeat from the wanted vehicle arrived within the timeout."""


class ReplyTimeoutError(LinkError, TimeoutError):
    """An awaited reply (matched message) did not arrive in time."""


class GeoError(FleetLinkError, ValueError):
    """A geodetic position or offset is out of range or not finite."""


class MissionValidationError(InvalidMissionError):
    """Mission items failed validation before upload; ``seq`` names the bad item if any."""

    def __init__(self, message: str, seq: int | None = None) -> None:
        super().__init__(message)
        self.seq = seq


class LatitudeOutOfRangeError(MissionValidationError):
    """An item's latitude is outside [-90, 90] degrees."""


class LongitudeOutOfRangeError(MissionValidationError):
    """An item's longitude is outside [-180, 180] degrees."""


class AltitudeOutOfRangeError(MissionValidationError):
    """An item's altitude is outside the configured bounds."""


class TooManyItemsError(MissionValidationError):
    """The mission has more items than the configured limit."""


class RouteError(FleetLinkError, ValueError):
    """A route cannot be turned into a mission (unknown site, empty route, bad kind)."""


class MissionFileError(FleetLinkError, ValueError):
    """A mission file (.plan / .waypoints) is malformed; ``line`` is 1-based when known."""

    def __init__(self, message: str, path: str | None = None, line: int | None = None) -> None:
        where = ""
        if path is not None:
            where = f"{path}:"
            if line is not None:
                where += f"{line}:"
            where += " "
        elif line is not None:
            where = f"line {line}: "
        super().__init__(where + message)
        self.path = path
        self.line = line


class ReadingDecodeError(FleetLinkError, ValueError):
    """A DEBUG_FLOAT_ARRAY does not carry a hazfleet reading in the documented layout."""


__all__ += [
    "LinkError",
    "ConnectionStringError",
    "InvalidSystemIdError",
    "LinkClosedError",
    "VehicleNotFoundError",
    "ReplyTimeoutError",
    "GeoError",
    "MissionValidationError",
    "LatitudeOutOfRangeError",
    "LongitudeOutOfRangeError",
    "AltitudeOutOfRangeError",
    "TooManyItemsError",
    "RouteError",
    "MissionFileError",
    "ReadingDecodeError",
]


# --- MAVLink 2 signing keys (fleet_link.signing). The messages name the file or
# the variable, never the key. ----------------------------------------------------


class SigningKeyError(FleetLinkError, ValueError):
    """A MAVLink 2 signing key could not be loaded (see the subclasses)."""


class SigningKeyFileError(SigningKeyError):
    """The key file is missing or unreadable (``path`` names it)."""

    def __init__(self, message: str, path: str | None = None) -> None:
        super().__init__(message)
        self.path = path


class EmptySigningKeyError(SigningKeyError):
    """The key file or ``HAZFLEET_SIGNING_KEY`` holds nothing (or only a newline)."""


class NonAsciiPassphraseError(SigningKeyError):
    """A passphrase with non-ASCII characters (MAVProxy hashes ASCII passphrases only)."""


__all__ += [
    "SigningKeyError",
    "SigningKeyFileError",
    "EmptySigningKeyError",
    "NonAsciiPassphraseError",
]
