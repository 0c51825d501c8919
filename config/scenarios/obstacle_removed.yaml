# A box on the path of step 2, removed at 14 s: the guard stops the robot before it (about 10 s into the
# run), the robot waits, then resumes and reaches the goal.
# The box is seen by the fake base's range sensors and bumpers only (not drawn by the fake camera).
name: obstacle_removed
description: start 1.2 m behind the goal facing it, a box on the path removed at t = 14 s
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
  - {name: box, x: [-0.3, 0.3], y: [-0.55, -0.35], remove: 14.0}   # s of world time
