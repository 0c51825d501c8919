# `omniservo run --config config/launch/robot.yaml`: the servo on a real robot, on its laptop.
# Paths are relative to this file's folder unless absolute.
base: pioneer3dx            # config/bases/ name or file (ARCOS or MAVLink)
port: /dev/ttyUSB0          # ARCOS: serial device or socket://host:port; MAVLink: optional URL (else the base file's)
camera: /dev/video0         # /dev/videoN, a camera index, a video file or an image folder
goal: ../../goals/lab       # goal folder saved with `omniservo goal` (image + calibration)
controller: robust          # config/controller/ name or file
vision: null                # optional pipeline settings YAML
cmd_timeout: 0.5            # s without a command before the driver zeroes the base
timeout: 300.0              # s before the run gives up
out: ../../runs             # run folders go here
