"""TLS for ``tls/HOST:PORT`` bus endpoints: the certificate files a session presents and checks.

:class:`BusTls` is checked when built (the files exist, a private key is private);
:func:`planner.bus.config.zenoh_config` writes it into the session's Zenoh settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from planner.bus.auth import check_private_file
from planner.bus.errors import BusConfigError


@dataclass(frozen=True)
class BusTls:
    """TLS files (PEM) for ``tls/HOST:PORT`` endpoints.

    The planner (listening) presents ``cert``/``key``; with ``ca`` it also requires
    every client to present a certificate signed by that CA (mutual TLS). A client
    checks the planner's certificate against ``ca`` (its name must match the
    endpoint's host) and, with ``cert``/``key``, presents its own.
    """

    ca: str | None = None
    cert: str | None = None
    key: str | None = None

    def __post_init__(self) -> None:
        if (self.cert is None) != (self.key is None):
            raise BusConfigError("--zenoh-tls-cert and --zenoh-tls-key go together")
        if self.ca is None and self.cert is None:
            raise BusConfigError("TLS needs --zenoh-tls-ca or --zenoh-tls-cert/--zenoh-tls-key")
        for what, name in (("CA certificate", self.ca), ("certificate", self.cert),
                           ("private key", self.key)):
            if name is not None and not Path(name).is_file():
                raise BusConfigError(f"TLS {what} {name}: no such file")
        if self.key is not None:
            check_private_file(Path(self.key), "TLS private key")
