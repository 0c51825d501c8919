# sim_paraboloid_640 scaled x2: 1280x960, the horizon at 300 px around (cx, cy).
model: unified        # Mei sphere model
xi: 1.0
fx: 300.0             # px
fy: 300.0             # px
skew: 0.0
cx: 639.5             # px
cy: 479.5             # px
distortion: [0.0, 0.0, 0.0, 0.0]   # k1 k2 p1 p2
width: 1280
height: 960
valid_annulus: {r_min: 60.0, r_max: 476.0}   # px around (cx, cy)
mounting: {yaw: 0.0, height: 0.50}           # rad, m (camera z = body down)
mirror: {type: paraboloid, a: 0.0334}        # m: z + a/2 = (x^2 + y^2) / (2a)
