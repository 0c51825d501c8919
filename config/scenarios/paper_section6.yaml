# The paper's Section VI simulation: start q0 = (sqrt 2, sqrt 2, pi/2), goal q_d = (0, 0, pi/2).
# The room is large (16 x 16 x 3 m): with the paper's gains an ideal unicycle ends step 1 about 7 m from
# the goal, so the walls are 8 m away from it. Boxes, pillars and posters stand along the walls.
name: paper_section6
description: Section VI of the paper, start (sqrt 2, sqrt 2, pi/2), in a 16 x 16 x 3 m hall
start: [sqrt(2), sqrt(2), pi/2]     # m, m, rad (world frame = goal frame)
goal: [0, 0, pi/2]
camera: sim_paraboloid_640
base: p3dx
camera_sensor: {noise_std: 1.0, seed: 0}   # grey levels: a real sensor never repeats a frame bit for bit
frame_rate: 15.0                    # Hz
world:
  wheel_base: 0.357                 # m (P3-DX)
  slip_std: 0.01
  encoder_noise_std: 0.002
  seed: 1
scene:
  seed: 6
  texel: 0.01                       # m
  room: {x: [-8.0, 8.0], y: [-8.0, 8.0], height: 3.0}
  boxes:
    - {name: crate_ne, x: [5.6, 6.6], y: [5.0, 5.8], z: [0.0, 0.9]}
    - {name: crate_stack, x: [5.8, 6.4], y: [5.2, 5.7], z: [0.9, 1.4]}
    - {name: cabinet_w, x: [-7.99, -7.2], y: [-1.5, 0.5], z: [0.0, 1.8]}
    - {name: bench_s, x: [-2.0, 1.0], y: [-7.99, -7.3], z: [0.0, 0.5]}
    - {name: table_n, x: [-4.5, -3.0], y: [6.4, 7.4], z: [0.7, 0.78]}
    - {name: crate_e, x: [7.0, 7.99], y: [-4.0, -3.0], z: [0.0, 1.1]}
  cylinders:
    - {name: pillar_1, centre: [4.0, 7.0], radius: 0.25, z: [0.0, 3.0]}
    - {name: pillar_2, centre: [-6.5, -6.5], radius: 0.3, z: [0.0, 3.0]}
    - {name: bin, centre: [-7.0, 3.5], radius: 0.3, z: [0.0, 0.7]}
  posters:
    - {wall: north, centre: [0.0, 1.5], size: [1.2, 0.9]}
    - {wall: east, centre: [1.5, 1.6], size: [0.9, 1.2]}
    - {wall: west, centre: [3.0, 1.4], size: [1.0, 0.7]}
    - {wall: south, centre: [4.0, 1.7], size: [1.4, 0.8]}
  landmarks: {count: 300}
