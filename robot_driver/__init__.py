"""Drivers for mobile bases: Pioneer-class robots over ARCOS serial, and MAVLink ground vehicles.

Every base implements :class:`robot_driver.base.Base`; the driver loop with its safety layer
(limits, command timeout, e-stop) works on that interface only.
"""
