"""The process shells of a run: each module is one OS process (``python -m omniservo.nodes.<name>``).

Every node takes the bus arguments (``--run-id``, ``--listen``, ``--connect``; see :mod:`omniservo.bus`),
publishes ``heartbeat/<node>`` from its main loop (so a stuck loop stops its heartbeat), logs on the
``log`` topic and to stderr, and stops in order on SIGINT/SIGTERM.

=============== ===============================================================================
node            what it does
=============== ===============================================================================
simbase_node    SIL: the world (ground truth) + a fake Pioneer on a pty or a fake rover on UDP;
                publishes ``sim/ground_truth``
camera_node     SIL: renders the fake omnicamera from the latest ``sim/ground_truth``; publishes
                ``camera/image``
vision_node     ``camera/image`` → vision pipeline against the goal folder → ``vision/measurement``
controller_node ``vision/measurement`` → servo controller → ``controller/cmd_vel``, ``controller/state``
driver_node     ``controller/cmd_vel``, ``estop`` → driver loop + base → ``base/odom``, ``base/status``
recorder_node   every topic → MCAP log
=============== ===============================================================================

The fake camera is its own process and renders from the ground truth on the bus (not co-located with
the fake base): rendering is the heaviest work of a SIL run and gets its own core, while the fake base
keeps its real-time protocol thread free of it. A frame's stamp is the stamp of the ground-truth
sample it was rendered from.
"""
