"""What every channel does with a socket it is done with."""

from __future__ import annotations

import contextlib
import socket


def close_socket(sock: socket.socket) -> None:
    """Shut it down and close it, whatever state it is in."""
    with contextlib.suppress(OSError):
        sock.shutdown(socket.SHUT_RDWR)
    with contextlib.suppress(OSError):
        sock.close()
