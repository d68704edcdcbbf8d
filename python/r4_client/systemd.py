"""systemd's readiness protocol (sd_notify), for a controller run as
``r4-controller@NAME.service``: that unit is ``Type=notify``, and an external instance takes
``r4-controller``'s place in it (same pid, after exec), so the program itself says READY=1
once its ports exist and STOPPING=1 when it stops. Without ``NOTIFY_SOCKET`` (not under
systemd) nothing is sent."""

import os
import socket


def notify(state: str) -> bool:
    """Sends ``state`` (``"READY=1"``, ``"STOPPING=1"``) to systemd's notification socket;
    True when it was sent. Failures are not errors: the controller runs without systemd too."""
    address = os.environ.get("NOTIFY_SOCKET")
    if not address:
        return False
    if address.startswith("@"):
        address = "\0" + address[1:]  # an abstract socket
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            s.sendto(state.encode(), address)
        return True
    except OSError:
        return False
