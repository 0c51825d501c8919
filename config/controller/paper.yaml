# The law exactly as published (Mariottini, Prattichizzo, Oriolo): step 1 eqs. (11)-(17), step 2 eqs. (19)-(20).
# Gains of the paper's simulation (Sec. VI); switch threshold of its experiment (Sec. VII).
mode: paper
k1: 0.4              # 1/s
k2: 3.0              # 1/s
beta: 17             # odd; y2^(beta/gamma)
gamma: 19            # odd
d_hat0: 4.0          # m, initial distance estimate (> d0; an upper bound of the room size)
tau_v_deg: 7.0       # deg, step 1 -> step 2 when |y1| and |y2| are below this
k_t: 10.0            # m/s per rad of mean arc length s
s_tol: 1.0e-3        # rad, stop when s is below this
max_measurement_age: 0.5   # s
limits: null         # no saturation (the paper's simulation); the study adds the base's limits
