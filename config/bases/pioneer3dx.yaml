# Pioneer 3-DX over ARCOS/P2OS serial (or a simulator at socket://host:8101).
# Conversion factors are ARIA's params/p3dx.p values (protocol units, used only by the codec side);
# everything else is SI (m, rad, s).
protocol: arcos
model: Pioneer 3-DX
class: Pioneer
subclass: p3dx
baud: 9600                      # host serial rate at power-up (ignored on pseudo-terminals and sockets)
velocity_command: vel_rvel      # vel_rvel (VEL + RVEL) or vel2 (independent wheel speeds)
conversion:
  dist_conv_factor: 0.485       # mm per XPOS/YPOS unit
  vel_conv_factor: 1.0          # mm/s per wheel velocity unit
  angle_conv_factor: 0.0015339808   # rad per THPOS unit (2 pi / 4096)
  range_conv_factor: 1.0       # mm per sonar range unit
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
