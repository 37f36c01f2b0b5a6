"""Byte transports under an endpoint: pyserial URLs, file descriptors (ptys), the sim wire.

A transport is anything with ``write(bytes)``, ``read(timeout_s) -> bytes`` (whatever has
arrived, waiting at most ``timeout_s`` for the first byte) and ``close()``; the simulated
wire's ends (:class:`link.wire.WireEnd`) are one.

pyserial pitfalls handled here (docs/reference.md §6): ``loop://`` blocks forever on a write
larger than its 4096-byte queue with no reader, so every serial write has a timeout and
fails with a clear error instead; a pty ignores the baud rate, so timing that matters is
modelled by the simulated wire, never expected from a pty. URLs are opened with pyserial
itself (``mavutil`` would take any string containing ':' for UDP).
"""

from __future__ import annotations

import os
import queue
import select
import tty
from typing import Protocol

import serial

from link.errors import LinkError

#: Schemes pyserial's ``serial_for_url`` understands; anything else is refused up front.
SERIAL_URL_SCHEMES = ("loop", "socket", "rfc2217", "spy", "alt", "hwgrep", "cp2110")
WRITE_TIMEOUT_S = 2.0


class Transport(Protocol):
    def write(self, data: bytes) -> None: ...
    def read(self, timeout_s: float = 0.0) -> bytes: ...
    def close(self) -> None: ...


def url_scheme(url: str) -> str | None:
    """``'loop'`` for ``loop://``; None for a plain device path."""
    return url.split("://", 1)[0].lower() if "://" in url else None


class SerialTransport:
    """A pyserial port or URL: a real UART (``/dev/ttyUSB0``), ``loop://``, ``socket://…``."""

    def __init__(self, url: str, baud: int = 115_200) -> None:
        scheme = url_scheme(url)
        if scheme is not None and scheme not in SERIAL_URL_SCHEMES:
            raise LinkError(f"unknown URL scheme '{scheme}://' in {url!r} "
                            f"(serial schemes: {', '.join(SERIAL_URL_SCHEMES)})")
        try:
            # exclusive=True takes an advisory lock on real ports, so a port another
            # program holds is reported as busy instead of being read by both.
            self._port = serial.serial_for_url(url, baudrate=baud, timeout=0,
                                               write_timeout=WRITE_TIMEOUT_S, exclusive=True)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise LinkError(f"cannot open {url}: {_one_line(exc)}") from None
        self.url = url

    def write(self, data: bytes) -> None:
        try:
            self._port.write(data)
        except (serial.SerialTimeoutException, queue.Full):  # loop:// raises queue.Full
            raise LinkError(f"write to {self.url} timed out after {WRITE_TIMEOUT_S} s "
                            "(nobody is reading the other end)") from None
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"write to {self.url} failed: {_one_line(exc)}") from None

    def read(self, timeout_s: float = 0.0) -> bytes:
        port = self._port
        try:
            waiting = port.in_waiting
            if waiting:
                return port.read(waiting)
            if timeout_s <= 0:
                return b""
            port.timeout = timeout_s
            try:
                first = port.read(1)
            finally:
                port.timeout = 0
            if not first:
                return b""
            return first + port.read(port.in_waiting)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"read from {self.url} failed: {_one_line(exc)}") from None

    def close(self) -> None:
        self._port.close()


class FdTransport:
    """A raw file descriptor, e.g. the master side of a pty."""

    def __init__(self, fd: int, name: str = "fd") -> None:
        self._fd = fd
        self.name = name

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            written = os.write(self._fd, view)
            view = view[written:]

    def read(self, timeout_s: float = 0.0) -> bytes:
        ready, _, _ = select.select([self._fd], [], [], max(0.0, timeout_s))
        if not ready:
            return b""
        try:
            return os.read(self._fd, 65536)
        except OSError:  # EIO: the other side of the pty is gone
            return b""

    def close(self) -> None:
        try:
            os.close(self._fd)
        except OSError:
            pass


class PtyPair:
    """A pseudo-terminal: ``master`` here, ``slave_path`` for another process to open
    (with :class:`SerialTransport`), like a null-modem cable. Both sides are raw."""

    def __init__(self) -> None:
        self._master_fd, self._slave_fd = os.openpty()
        tty.setraw(self._slave_fd)
        self.slave_path = os.ttyname(self._slave_fd)
        self.master = FdTransport(self._master_fd, "pty-master")

    def slave(self) -> FdTransport:
        """The slave side as a transport in this process (for an in-process loopback)."""
        return FdTransport(os.dup(self._slave_fd), "pty-slave")

    def close(self) -> None:
        self.master.close()
        try:
            os.close(self._slave_fd)
        except OSError:
            pass


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
