"""omniservo: image-based visual servoing of a unicycle robot with a central catadioptric camera.

The runtime package: it composes ``vision``, ``controller``, ``robot_driver`` and ``sim_hw`` into
processes, and holds the message types, the bus, the launcher, the recorder, replay, reports and the
``omniservo`` command.
"""

__version__ = "0.1.0"
