"""Lockstep SIL: the whole loop on one simulated clock, deterministic and faster than real time.

:mod:`omniservo.lockstep.run` runs one (``omniservo sim --lockstep``); :mod:`omniservo.study.sil` runs
campaigns of them (``omniservo study sil``). Importing this package registers the ``lockstep://`` serial
ports with pyserial (:mod:`omniservo.lockstep.protocol_lockstep`).
"""

import serial

if "omniservo.lockstep" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("omniservo.lockstep")
