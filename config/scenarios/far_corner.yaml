# A long way back: the start is in a corner of the room, 4.5 m from the goal, facing away from it.
name: far_corner
description: start in the room's corner, 4.5 m from the goal, facing away
start: [3.2, 3.2, pi/4]
camera: sim_paraboloid_640
base: p3dx
camera_sensor: {noise_std: 1.0, seed: 0}   # grey levels: a real sensor never repeats a frame bit for bit
frame_rate: 15.0
world: {seed: 4}
scene:
  seed: 13
  room: {x: [-4.0, 4.0], y: [-4.0, 4.0], height: 3.0}
  boxes:
    - {name: crate_a, x: [-3.5, -2.7], y: [2.8, 3.6], z: [0.0, 0.9]}
    - {name: crate_b, x: [2.6, 3.6], y: [-3.6, -2.8], z: [0.0, 0.6]}
  cylinders:
    - {name: pillar, centre: [-2.8, -2.8], radius: 0.25, z: [0.0, 3.0]}
    - {name: post, centre: [1.5, 3.4], radius: 0.1, z: [0.0, 1.2]}
  posters:
    - {wall: west, centre: [0.0, 1.5], size: [1.0, 0.7]}
    - {wall: north, centre: [-1.5, 1.6], size: [0.8, 0.8]}
  landmarks: {count: 300}
