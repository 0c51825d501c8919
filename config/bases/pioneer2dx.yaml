# Pioneer 2-DX over ARCOS/P2OS serial (or a simulator at socket://host:8101).
# Conversion factors are ARIA's params/p2dx.p values (protocol units, used only by the codec side);
# everything else is SI (m, rad, s).
protocol: arcos
model: Pioneer 2-DX
class: Pioneer
subclass: p2dx
baud: 9600                      # host serial rate at power-up (ignored on pseudo-terminals and sockets)
velocity_command: vel_rvel      # vel_rvel (VEL + RVEL) or vel2 (independent wheel speeds)
conversion:
  dist_conv_factor: 0.84       # mm per XPOS/YPOS unit
  vel_conv_factor: 1.0          # mm/s per wheel velocity unit
  angle_conv_factor: 0.0015339808   # rad per THPOS unit (2 pi / 4096)
  range_conv_factor: 0.268       # mm per sonar range unit
  diff_conv_factor: 0.0056      # rad/s = (right - left)[mm/s] / 2 * diff_conv_factor
  vel2_divisor: 20              # mm/s per VEL2 wheel unit
absolute_max:                   # the firmware's hard caps (ARIA MaxVelocity / MaxRVelocity)
  v: 2.2                       # m/s
  w: 8.7266                    # rad/s (500 deg/s)
limits:                         # applied by the driver, last, to every command (SI)
  max_v: 0.75                   # m/s
  max_w: 1.7453                 # rad/s (100 deg/s)
  max_acc_v: 0.3                # m/s^2
  max_acc_w: 1.7453             # rad/s^2 (100 deg/s^2)
  v_quantum: 0.001              # m/s, command resolution (VEL is an integer in mm/s)
  w_quantum: 0.017453           # rad/s, command resolution (RVEL is an integer in deg/s)
link:
  keepalive: 0.5                # s, longest gap between two commands to the base (watchdog is 2 s)
  sip_timeout: 0.6              # s without a SIP before the link counts as lost
  set_firmware_limits: true     # send SETV / SETRV from `limits` after connecting
  switch_to_baud: 38400         # serial only: HOSTBAUD to this when CONFIG says AUTOBAUD 2 (0 = never)
# The obstacle guard (robot_driver/collision.py). Footprint and sonar ring from ARIA's params/p2dx.p
# (RobotLengthFront, RobotLengthRear, RobotWidth; SonarUnit <n> <x> <y> <heading>), mm converted to m.
footprint:
  front: 0.210                  # m, centre of rotation to the front edge
  rear: 0.301                   # m, to the rear edge
  width: 0.425                  # m
sensors:
  sonar:
    count: 16                    # ARIA SonarNum: front ring 0-7, rear ring 8-15
    beam_width_deg: 30           # full cone of one transducer
    min_range: 0.1               # m, closer echoes are read as an obstacle at this range
    max_range: 5.0               # m, the firmware's "no echo" (5000 mm)
    units:                       # [SIP sonar number, x m (forward), y m (left), heading deg (CCW)]
      - [0, 0.069, 0.136, 90]
      - [1, 0.114, 0.119, 50]
      - [2, 0.148, 0.078, 30]
      - [3, 0.166, 0.027, 10]
      - [4, 0.166, -0.027, -10]
      - [5, 0.148, -0.078, -30]
      - [6, 0.114, -0.119, -50]
      - [7, 0.069, -0.136, -90]
      - [8, -0.157, -0.136, -90]
      - [9, -0.203, -0.119, -130]
      - [10, -0.237, -0.078, -150]
      - [11, -0.255, -0.027, -170]
      - [12, -0.255, 0.027, 170]
      - [13, -0.237, 0.078, 150]
      - [14, -0.203, 0.119, 130]
      - [15, -0.157, 0.136, 90]
  bumpers: {front: 5, rear: 5}  # bumper bits in the SIP (an accessory: all zero when not fitted)
  ledge_ir: false               # no ledge (cliff) IR on this model
guard:
  enabled: true                 # false switches the guard off (the driver warns at start)
  stop_margin: 0.10             # m ahead of / behind the footprint: no travel toward an obstacle in it
  side_margin: 0.03             # m beside it
  slow_margin: 0.40             # m: an obstacle inside scales the command by slow_factor
  slow_factor: 0.5
  approach_time: 0.6           # s: at the commanded speed for this long, then braking, it still stops
  deceleration: 0.3             # m/s^2 the approach counts on (the firmware's is higher)
  rotation_margin: 0.02         # m: a turn in place whose swept footprint comes this close is refused
  sensor_timeout: 1.0           # s without a reading from a sonar = stale = blocked on its side
