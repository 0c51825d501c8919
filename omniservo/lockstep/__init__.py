"""Lockstep SIL: the whole loop on one simulated clock, deterministic and faster than real time.

:mod:`omniservo.lockstep.run` runs one (``omniservo sim --lockstep``); :mod:`omniservo.study.sil` runs
campaigns of them (``omniservo study sil``). Importing this package registers the ``lockstep://`` ports
the drivers open through their usual code: pyserial's for ARCOS
(:mod:`omniservo.lockstep.protocol_lockstep`) and the MAVLink driver's link schemes
(:class:`omniservo.lockstep.lines.DatagramPort`).
"""

import serial

from omniservo.lockstep.lines import DatagramPort
from robot_driver import mavlink as _mavlink

if "omniservo.lockstep" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("omniservo.lockstep")
_mavlink.LINK_SCHEMES["lockstep"] = DatagramPort
