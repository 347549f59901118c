"""Why links do not hear a fleet, in one line that names the cause and what to do.

A link's counters (:class:`~fleet_link.endpoint.LinkCounters`) say, by the source sysid
the packets claim, what it heard and could not take:

* signed packets no key here verifies: a link with a key counts them as
  ``bad_signature`` (the vehicles sign with another key); a link without a key takes
  them unverified and counts them as ``signed_unverified`` (the vehicles sign, and drop
  what it sends unsigned);
* unsigned packets a link with a key dropped (``unsigned_dropped``): the vehicles do not
  sign.

A link that heard nothing at all may face no vehicle, or a vehicle that signs and so
never answers a station it cannot verify (``hazfleet sim``, and a real vehicle on a UDP
link that learns its ground station from what it hears).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from fleet_link.link import MavlinkLink

__all__ = ["sysid_ranges", "unverified_signers", "signing_mismatch", "silent_links",
           "link_trouble"]


def sysid_ranges(sysids: Iterable[int]) -> str:
    """``sysids 1-4``, ``sysid 7``, ``sysids 1-2, 5``."""
    ids = sorted(set(sysids))
    parts: list[str] = []
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        parts.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ("sysid " if len(ids) == 1 else "sysids ") + ", ".join(parts)


def _counts(links: Sequence[MavlinkLink], sysids: Iterable[int] | None
            ) -> tuple[dict[int, int], dict[int, int], bool]:
    """Signed packets no key verified and unsigned packets dropped, by sysid; whether a
    key was given."""
    keep = None if sysids is None else set(sysids)
    unverified: dict[int, int] = {}
    unsigned: dict[int, int] = {}
    keyed = False
    for link in links:
        c = link.counters
        keyed = keyed or link.signing is not None
        pairs = [(s, n, unverified) for s, n in c.signed_unverified_by_sysid.items()]
        pairs += [(s, k.bad_signature, unverified) for s, k in c.signing_by_sysid.items()]
        pairs += [(s, k.unsigned_dropped, unsigned) for s, k in c.signing_by_sysid.items()]
        for sysid, n, into in pairs:
            if n and (keep is None or sysid in keep):
                into[sysid] = into.get(sysid, 0) + n
    return unverified, unsigned, keyed


def unverified_signers(links: Sequence[MavlinkLink], sysids: Iterable[int]) -> str:
    """For links without a key: the line saying that vehicles ``sysids`` sign (they drop
    what is sent unsigned), or "" when none of them does (or a key is given)."""
    unverified, _unsigned, keyed = _counts(links, sysids)
    if keyed or not unverified:
        return ""
    return (f"{sum(unverified.values())} signed packets from {sysid_ranges(unverified)} that "
            "no key verifies: the vehicles use MAVLink 2 signing and drop what is sent "
            "unsigned; pass the vehicles' --signing-key")


def signing_mismatch(links: Sequence[MavlinkLink], sysids: Iterable[int] | None = None) -> str:
    """The line naming a signing mismatch the links' counters show ("" if none)."""
    unverified, unsigned, keyed = _counts(links, sysids)
    if unverified:
        fingerprint = next((link.signing.config.fingerprint for link in links
                            if link.signing is not None), "")
        ours = f"ours has fingerprint {fingerprint}" if keyed else "no --signing-key given"
        return (f"{sum(unverified.values())} signed packets from {sysid_ranges(unverified)} "
                f"that no key verifies ({ours}): pass the vehicles' --signing-key")
    if unsigned:
        return (f"{sum(unsigned.values())} unsigned packets from {sysid_ranges(unsigned)} "
                "were dropped (signing is on): the vehicles do not sign; provision them with "
                "the key (MAVProxy `signing setup`) or drop --signing-key")
    return ""


def silent_links(links: Sequence[MavlinkLink]) -> list[str]:
    """The connection strings of the links that have heard no datagram at all."""
    return [str(link.endpoint) for link in links if link.counters.datagrams_received == 0]


def link_trouble(links: Sequence[MavlinkLink]) -> str:
    """Why the links may not hear the fleet: a signing mismatch, or links that heard
    nothing (a vehicle that signs answers no station it cannot verify); "" if neither."""
    mismatch = signing_mismatch(links)
    if mismatch:
        return mismatch
    silent = silent_links(links)
    if not silent:
        return ""
    keyed = any(link.signing is not None for link in links)
    hint = ("if they sign with another key, give --signing-key theirs" if keyed
            else "if they sign, pass the vehicles' --signing-key")
    return (f"nothing heard on {', '.join(silent)}: no vehicle there, or one with MAVLink 2 "
            f"signing, which answers only packets it verifies ({hint})")
