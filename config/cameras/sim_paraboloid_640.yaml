# Simulated paraboloidal catadioptric camera, 640x480 (the unified / Mei sphere model with xi = 1).
# The horizon is the circle of radius fx = 150 px around (cx, cy); the robot (nadir) is masked by r_min.
model: unified        # Mei sphere model
xi: 1.0
fx: 150.0             # px  (gamma = f * a for the mirror below)
fy: 150.0             # px
skew: 0.0
cx: 319.5             # px
cy: 239.5             # px
distortion: [0.0, 0.0, 0.0, 0.0]   # k1 k2 p1 p2
width: 640
height: 480
valid_annulus: {r_min: 30.0, r_max: 238.0}   # px around (cx, cy)
mounting: {yaw: 0.0, height: 0.50}           # rad, m (camera z = body down)
mirror: {type: paraboloid, a: 0.0334}        # m: z + a/2 = (x^2 + y^2) / (2a)
