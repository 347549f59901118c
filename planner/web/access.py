"""Who may open the live map: a random token, as Jupyter's server does it.

The monitor makes a :class:`PageToken` when it starts and prints the page's URL with the
token once (``http://127.0.0.1:8765/?token=...``, the monitor's first line); nothing
logs it afterwards. Every request must carry it (:func:`token_middleware`): in the
``token`` query parameter, in the cookie the page sets when it is opened with the token
(``hazfleet-token-PORT``: per port, as cookies are per host), or in an
``Authorization: token ...`` header (scripts). Anything else gets 401. Opening ``/``
with a right token sets the cookie (HttpOnly, SameSite=Strict) and redirects to ``/``,
so the token leaves the address bar and the history.

A request that changes something (``POST``) must also come from the page itself: JSON,
and an ``Origin`` (when the browser sends one, as it does for every POST) that is this
server's.
"""

from __future__ import annotations

import hmac
import logging
import secrets
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

from aiohttp import web

log = logging.getLogger(__name__)

__all__ = ["PageToken", "token_middleware"]

_UNAUTHORIZED = ("401 Unauthorized: this page needs the token that `hazfleet monitor --web` "
                 "printed (open the URL it printed, which holds ?token=...)\n")


@dataclass(frozen=True)
class PageToken:
    """A random token (``secrets.token_urlsafe``, 32 bytes) and the cookie that carries
    it for one port. ``repr`` leaves the token out."""

    value: str = field(default_factory=lambda: secrets.token_urlsafe(32), repr=False)

    def cookie_name(self, port: int) -> str:
        return f"hazfleet-token-{port}"

    def matches(self, given: str | None) -> bool:
        """Whether ``given`` is the token (compared in constant time)."""
        return bool(given) and hmac.compare_digest(given.encode(), self.value.encode())

    def carried_by(self, request: web.Request, port: int) -> str | None:
        """How ``request`` carries the right token (``query``, ``cookie``, ``header``), or
        None when it does not."""
        if self.matches(request.query.get("token")):
            return "query"
        if self.matches(request.cookies.get(self.cookie_name(port))):
            return "cookie"
        scheme, _, given = request.headers.get("Authorization", "").partition(" ")
        if scheme.lower() == "token" and self.matches(given.strip()):
            return "header"
        return None


def _same_origin(request: web.Request) -> bool:
    origin = request.headers.get("Origin")
    if origin is None:  # not a browser's request (a script with the token)
        return True
    return origin == f"{request.scheme}://{request.host}"


def token_middleware(token: PageToken, port: Callable[[], int]
                     ) -> Callable[[web.Request, Callable[[web.Request], Awaitable[web.StreamResponse]]],
                                   Awaitable[web.StreamResponse]]:
    """An aiohttp middleware that lets through only requests carrying ``token`` (see the
    module docstring); ``port()`` is the bound port (the cookie's name)."""

    @web.middleware
    async def check(request: web.Request,
                    handler: Callable[[web.Request], Awaitable[web.StreamResponse]]
                    ) -> web.StreamResponse:
        how = token.carried_by(request, port())
        if how is None:
            return web.Response(status=401, text=_UNAUTHORIZED,
                                headers={"Cache-Control": "no-store"})
        if request.method == "POST" and (
                not _same_origin(request) or request.content_type != "application/json"):
            return web.json_response({"accepted": False,
                                      "reason": "a control request must come from the page"},
                                     status=403)
        if how == "query" and request.method == "GET" and request.path == "/":
            response = web.HTTPSeeOther("/")  # the token leaves the address bar
            response.set_cookie(token.cookie_name(port()), token.value, httponly=True,
                                samesite="Strict", path="/")
            response.headers["Cache-Control"] = "no-store"
            raise response
        return await handler(request)

    return check
