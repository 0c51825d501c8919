# An obstacle that crosses the path of step 2 (a trolley pushed by at 0.15 m/s): it is on the path from
# about 4 s to 11 s, so it is there before the robot comes near, whichever base; the guard slows and stops
# the robot before it, and the robot goes on once it has passed. (The guard takes obstacles as standing
# still: one that walks into the side of a robot already in its lane is not avoided; docs/safety.md.)
# The box is seen by the fake base's range sensors and bumpers only (not drawn by the fake camera).
name: obstacle_crossing
description: start 1.2 m behind the goal facing it, a 0.6 m box crossing the path at 0.15 m/s
start: [0.05, -1.2, pi/2]
camera: sim_paraboloid_640
base: p3dx
camera_sensor: {noise_std: 1.0, seed: 0}   # grey levels: a real sensor never repeats a frame bit for bit
frame_rate: 15.0
world: {seed: 2}
scene:
  seed: 11
  room: {x: [-4.0, 4.0], y: [-4.0, 4.0], height: 3.0}
  boxes:
    - {name: crate_a, x: [2.4, 3.2], y: [1.5, 2.3], z: [0.0, 0.8]}
    - {name: crate_b, x: [-3.6, -2.6], y: [-3.0, -2.2], z: [0.0, 1.2]}
    - {name: shelf, x: [-3.99, -3.5], y: [0.5, 2.5], z: [0.0, 2.0]}
  cylinders:
    - {name: pillar, centre: [2.5, -2.5], radius: 0.2, z: [0.0, 3.0]}
  posters:
    - {wall: north, centre: [0.5, 1.5], size: [0.9, 0.7]}
    - {wall: south, centre: [-1.0, 1.4], size: [0.8, 0.6]}
  landmarks: {count: 300}
obstacles:
  - {name: trolley, x: [-1.3, -0.7], y: [-0.5, -0.1], appear: 1.0, velocity: [0.15, 0.0], remove: 20.0}
