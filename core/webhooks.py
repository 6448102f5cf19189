"""Where a webhook may point: public addresses only, unless the deployment allows private ones.

A caller's URL is resolved when the job is created and again before each delivery (a name
can resolve elsewhere later), and every address it resolves to must be public: not
loopback, link-local (cloud metadata services live there), private, multicast, reserved or
unspecified. Deliveries do not follow redirects.
"""

from __future__ import annotations

import ipaddress
import socket
from urllib.parse import urlsplit

MAX_URL_LENGTH = 2000


def webhook_problem(url: str, allow_private: bool) -> str | None:
    """Why ``url`` may not receive webhooks, or None where it may."""
    if len(url) > MAX_URL_LENGTH:
        return f"longer than {MAX_URL_LENGTH} characters"
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as error:
        return f"not a URL ({error})"
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return "not an http:// or https:// URL with a host"
    if parts.username or parts.password:
        return "credentials in the URL are not accepted"
    if allow_private:
        return None
    try:
        addresses = {
            info[4][0]
            for info in socket.getaddrinfo(
                parts.hostname, port or (443 if parts.scheme == "https" else 80),
                type=socket.SOCK_STREAM,
            )
        }  # fmt: skip
    except (socket.gaierror, UnicodeError):
        return f"the host {parts.hostname!r} does not resolve"
    for address in sorted(addresses):
        ip = ipaddress.ip_address(address.split("%", 1)[0])
        if not ip.is_global:
            return (
                f"the host {parts.hostname!r} resolves to {ip}, a {_kind(ip)} address; webhooks "
                "go to public addresses only (PANOPLAN_WEBHOOK_ALLOW_PRIVATE)"
            )
    return None


def _kind(ip: ipaddress.IPv4Address | ipaddress.IPv6Address) -> str:
    for kind in ("loopback", "link_local", "private", "multicast", "unspecified"):
        if getattr(ip, f"is_{kind}"):
            return kind.replace("_", "-")
    return "reserved"
