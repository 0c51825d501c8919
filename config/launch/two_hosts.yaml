# A run across two machines: the driver, camera and vision on the robot's laptop, the controller and the
# recorder on a workstation (with the live view), over the lab's network.
#   1. once, on one machine:  omniservo bus certs --out certs/lab --config config/launch/two_hosts.yaml
#      then copy certs/lab/ca.crt and robot.crt/robot.key to the robot (the rest stays on the workstation)
#   2. on the robot:          omniservo run --config config/launch/two_hosts.yaml --run-id lab-001
#   3. on the workstation:    omniservo run --config config/launch/two_hosts.yaml --run-id lab-001 --viz
#   e-stop from any machine with a certificate of the run:
#                             omniservo stop --config config/launch/two_hosts.yaml --run-id lab-001 --as NAME
# Paths are relative to this file's folder unless absolute.
base: pioneer3dx
port: /dev/ttyUSB0
camera: /dev/video0
goal: ../../goals/lab
controller: robust
cmd_timeout: 0.5            # s without a command before the driver zeroes the base (the link's cuts too)
timeout: 300.0
out: ../../runs             # each host writes <out>/<run id>/<host>/
hosts:                      # name: address the others dial (a host dials the hosts listed before it)
  robot: 192.168.1.10
  station: 192.168.1.20     # or {address: ..., port: 7447, listen: 0.0.0.0}
nodes:                      # every node on exactly one host
  driver: {host: robot}
  camera: {host: robot}
  vision: {host: robot}
  recorder.robot: {host: robot}   # the robot keeps its own log too: a cut link loses nothing of it
  controller: {host: station}
  recorder: {host: station}
bus:
  certs: ../../certs/lab    # ca.crt, <host>.crt, <host>.key (omniservo bus certs)
  port: 7447                # every host's router listens here with TLS
  link_timeout: 5.0         # s without a heartbeat from the other host before this host ends the run
  wait: 120                 # s to wait at start for the other host's nodes
  frames: 5                 # camera frames a second to the other host (all: every one; 0: none); the
                            # robot's nodes and its own log get every frame
