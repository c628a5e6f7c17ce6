"""`BoardLink`: the knee board's serial link, opened with the HELLO handshake, read raw by the tick.

pyserial opens and configures the port; once the board has answered HELLO_REQUEST the port is
non-blocking and the tick reads its file descriptor with ``os.read`` (`BoardLink.feed`). The
protocol is docs/board-protocol.md.
"""

from __future__ import annotations

import contextlib
import os
import time

import serial

from ..errors import PlantError
from . import kneeboard as kb
from .yost import make_nonblocking


class BoardLink:
    """The knee board link: pyserial to open, raw fd for the tick.

    ``fd`` is -1 while the link is closed or lost; ``decoder`` holds the frames the tick has
    not taken yet; ``hello`` is the payload of the board's latest HELLO.
    """

    def __init__(self, port: str, baud: int) -> None:
        self.port = port
        self.baud = baud
        self.serial: serial.Serial | None = None
        self.fd = -1
        self.decoder = kb.FrameDecoder(accept=frozenset({kb.MsgType.SAMPLE, kb.MsgType.HELLO,
                                                         kb.MsgType.NACK}))
        self.hello: tuple | None = None

    def open_and_handshake(self, timeout_s: float = 2.0, resend_s: float = 0.25) -> tuple:
        """Open the port, ask for HELLO every ``resend_s`` until one comes or ``timeout_s`` passes.

        Blocking, not for the tick. A board still booting, or a host busy with the other ports,
        may miss the first request; asking again costs nothing before the loop runs.
        """
        try:
            s = serial.Serial(self.port, self.baud, timeout=0.01, write_timeout=0.1, exclusive=True)
        except (OSError, serial.SerialException) as exc:
            raise PlantError(f"{self.port}: cannot open the knee board ({exc}); check the cable and "
                             "the profile's board_port") from None
        try:
            s.reset_input_buffer()
            request = kb.encode_frame(kb.MsgType.HELLO_REQUEST, 0, 0)
            dec = kb.FrameDecoder()
            now = time.monotonic()
            deadline, resend_at = now + timeout_s, now
            while now < deadline:
                if now >= resend_at:
                    s.write(request)
                    resend_at = now + resend_s
                dec.feed(s.read(256))
                now = time.monotonic()
                while (fr := dec.next()) is not None:
                    if fr[0] == kb.MsgType.HELLO:
                        fd = s.fileno()
                        make_nonblocking(fd)
                        self.decoder.reset()
                        self.decoder.feed(dec.pending())  # in step with the frames
                        self.serial = s
                        self.hello = fr[3]
                        self.fd = fd  # published last: from here on the tick reads it
                        return fr[3]
        except (OSError, serial.SerialException):
            pass
        with contextlib.suppress(OSError, serial.SerialException):
            s.close()
        raise PlantError(f"{self.port}: the knee board did not answer HELLO_REQUEST within "
                         f"{timeout_s:g} s; check the cable, its power and board_baud")

    def feed(self) -> bool:
        """Move the board's waiting bytes into `decoder`; False when the port is gone (the tick's read)."""
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return True
        except OSError:
            data = b""
        if not data:
            return False
        self.decoder.feed(data)
        return True

    def close(self) -> None:
        s, self.serial, self.fd = self.serial, None, -1
        if s is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                s.close()
