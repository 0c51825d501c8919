# A short baseline: the start is 0.5 m from the goal and turned by 0.4 rad (hard for the epipoles).
name: close_start
description: start 0.5 m from the goal, heading off by 0.4 rad
start: [0.3, 0.4, pi/2 + 0.4]
camera: sim_paraboloid_640
base: p3dx
camera_sensor: {noise_std: 1.0, seed: 0}   # grey levels: a real sensor never repeats a frame bit for bit
frame_rate: 15.0
world: {seed: 3}
scene:
  seed: 12
  room: {x: [-4.0, 4.0], y: [-4.0, 4.0], height: 3.0}
  boxes:
    - {name: crate_a, x: [1.6, 2.4], y: [2.0, 2.6], z: [0.0, 0.7]}
    - {name: crate_b, x: [-2.8, -2.0], y: [-2.6, -1.8], z: [0.0, 1.0]}
  cylinders:
    - {name: pillar, centre: [-2.0, 2.5], radius: 0.2, z: [0.0, 3.0]}
  posters:
    - {wall: east, centre: [0.0, 1.5], size: [0.8, 0.8]}
  landmarks: {count: 300}
