"""pyserial's ``lockstep://NAME`` ports: the driver's end of a lockstep run's simulated serial line.

Registered with ``serial.protocol_handler_packages`` by :mod:`omniservo.lockstep` so that the ARCOS driver
opens its port with ``serial.serial_for_url`` exactly as it opens ``/dev/ttyUSB0``; reads never block
(the driver asks with timeout 0), and ``wait_readable(timeout)`` lets simulated time pass instead of a
``select`` on a file descriptor.
"""

from __future__ import annotations

from serial.serialutil import PortNotOpenError, SerialBase, SerialException

from omniservo.lockstep.lines import lookup


class Serial(SerialBase):
    def open(self) -> None:
        if self._port is None:
            raise SerialException("port must be configured before it can be used")
        if self.is_open:
            raise SerialException("port already open")
        try:
            self._line = lookup(str(self._port))
        except OSError as e:
            raise SerialException(str(e)) from None
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def _reconfigure_port(self) -> None:  # baud changes: the line's timing model does not follow them
        pass

    @property
    def in_waiting(self) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        return self._line.in_waiting

    def read(self, size: int = 1) -> bytes:
        if not self.is_open:
            raise PortNotOpenError()
        return self._line.read(size)

    def write(self, data) -> int:
        if not self.is_open:
            raise PortNotOpenError()
        data = bytes(data)
        self._line.to_base(data)
        return len(data)

    def wait_readable(self, timeout: float) -> bool:
        if not self.is_open:
            raise PortNotOpenError()
        return self._line.wait_readable(timeout)

    def flush(self) -> None:
        pass

    def reset_input_buffer(self) -> None:
        if self.is_open:
            self._line.read(1 << 30)

    def reset_output_buffer(self) -> None:
        pass

    def fileno(self) -> int:
        raise SerialException(f"{self._port}: a lockstep line has no file descriptor (use wait_readable)")
