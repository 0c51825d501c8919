# An ArduPilot Rover (skid-steer or Ackermann) driven over MAVLink 2 in GUIDED mode with
# velocity + yaw-rate setpoints. See robot_driver/mavlink.py for the connection sequence and frames.
protocol: mavlink
name: ardurover
model: ArduPilot Rover (MAVLink 2, GUIDED velocity + yaw rate)
# Link URL: udpout:HOST:PORT (driver speaks first), udpin:HOST:PORT (listen), tcp:HOST:PORT
# (SITL: tcp:127.0.0.1:5760), or a serial port such as /dev/ttyUSB0 (then baud applies).
url: udpin:0.0.0.0:14550
baud: 115200              # bit/s, serial ports only (telemetry radios are often 57600)
system_id: 1              # the vehicle (MAV_SYSID)
component_id: 1           # its autopilot
gcs_system_id: 255        # this driver (the vehicle's MAV_GCS_SYSID)
telemetry_rate: 10.0      # Hz asked for LOCAL_POSITION_NED, ATTITUDE, SYS_STATUS, BATTERY_STATUS
keepalive_period: 0.1     # s between setpoints (>= 5 Hz; Rover stops after 3 s without one)
link_timeout: 3.0         # s without a vehicle heartbeat = link lost
arm_retry_period: 2.0     # s between arming attempts (ArduPilot refuses until the EKF has a position)
arm_timeout: 90.0         # s to wait until it arms in GUIDED (from power-on a Rover needs ~40 s with GPS)
mode_retry_period: 1.0    # s between requests for GUIDED while it shows another mode (the end of its boot
                          # resets the mode to INITIAL_MODE, MANUAL by default)
ack_timeout: 1.0          # s to wait for a COMMAND_ACK
sensor_rate: 20.0         # Hz asked for DISTANCE_SENSOR (the guard's rangefinders); OBSTACLE_DISTANCE
                          # comes from the proximity bridge (a companion computer) at its own rate
# Applied by the driver loop, last, whatever the controller asked (SI units).
limits:
  max_v: 1.0              # m/s   (keep at or below the vehicle's WP_SPEED)
  max_w: 1.5              # rad/s
  max_acc_v: 1.0          # m/s^2
  max_acc_w: 3.0          # rad/s^2
  v_quantum: 0.0          # m/s, command resolution (float setpoints: continuous)
  w_quantum: 0.0          # rad/s
# MAVLink 2 signing (optional). key_file: 32 raw bytes or 64 hex digits, relative to this file's
# folder unless absolute or ~/...; otherwise key_env names an environment variable holding 64 hex
# digits. Neither set (or the variable empty) = no signing.
signing:
  key_file: null
  key_env: OMNISERVO_MAVLINK_KEY
# The obstacle guard (robot_driver/collision.py): the rover's footprint and its proximity sensors. The
# driver reads DISTANCE_SENSOR and OBSTACLE_DISTANCE from any component of the vehicle's system (the
# autopilot routes a companion computer's messages to the ground station).
footprint:
  front: 0.25             # m, centre of rotation to the front edge
  rear: 0.25              # m
  width: 0.40             # m
sensors:
  rangefinders:           # DISTANCE_SENSOR by id (the autopilot's RNGFND1 ...), body frame, m and deg CCW;
                          # a packet whose orientation is not this heading (within 22.5 deg) is refused
    - {id: 0, x: 0.25, y: 0.0, heading_deg: 0, beam_width_deg: 10, min_range: 0.05, max_range: 8.0}
  obstacle_distance:      # OBSTACLE_DISTANCE (sectors of 5 deg, any increment and offset resampled to
                          # them): the sectors the guard needs; each is published as a Range
    x: 0.0
    y: 0.0
    from_deg: -45         # CCW from ahead: 45 deg to the right ...
    to_deg: 45            # ... to 45 deg to the left
    min_range: 0.1
    max_range: 8.0
guard:
  enabled: true           # false switches the guard off (the driver warns at start)
  stop_margin: 0.15       # m ahead of / behind the footprint
  side_margin: 0.03       # m beside it
  slow_margin: 0.50       # m
  slow_factor: 0.5
  approach_time: 0.6      # s: a sensor period, the link and the autopilot's response, with margin
  deceleration: 0.5       # m/s^2 the approach counts on: at most the vehicle's braking (ATC_DECEL_MAX,
                          # ATC_ACCEL_MAX when that is 0); the SIL world brakes at 0.5
  rotation_margin: 0.02   # m
  sensor_timeout: 0.5     # s without a reading = stale = blocked on its side
