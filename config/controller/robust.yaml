# The default for robots: the paper's laws with the safeguards described in controller/servo.py.
mode: robust
k1: 0.4              # 1/s (paper)
k2: 3.0              # 1/s (paper)
beta: 17
gamma: 19
d_hat0: 10.0         # m, upper bound of the room size
tau_v_deg: 7.0       # deg, a zero crossing of y2 below this also ends step 1
k_t: 10.0            # m/s per rad of mean arc length s
s_tol: 2.0e-4        # rad: 1 mm to 1.1 cm along the axis (s changes by 0.018-0.3 rad/m in the paper's room)
max_measurement_age: 0.5   # s
rotate_target_deg: 45.0    # alpha: y1 held at -sign(y2)·alpha in step 1 (robot spirals toward the axis)
s_per_metre: 0.3     # rad/m, upper bound of ds/dd for the scene (time scaling near the end of step 1)
good_min_distance: 0.05   # m, step 1's least distance while the vision says good (s is 0 abeam of the goal)
y2_tol_deg: 0.3
heading_tol_deg: 0.1
done_count: 3
max_refinements: 2
# Pioneer 3-DX limits (the base's configuration overrides these when given, with its command resolution
# v_quantum m/s and w_quantum rad/s: ARCOS 0.001 and 0.017453, MAVLink 0)
limits: {max_v: 0.75, max_w: 1.7453, max_acc_v: 1.0, max_acc_w: 5.236}
stop_margin: 0.5     # the stopping bounds of steps 1 and 2 plan with this fraction of limits.max_acc_v
# step 2: heading held from the relative rotation, lateral steering on a smoothed y2 while s > steer_min_s
# (short baseline included)
k_heading: 3.0       # 1/s
lateral_gain: 1.5    # heading target -lateral_gain * y2 (> 1: the lateral offset shrinks faster than d)
steer_min_s: 0.002   # rad: 0.7 to 11 cm from the goal, by direction
lateral_smoothing: 0.15   # weight of a new y2 in the exponential average used for steering
