name: clelia_dj
description: Sec IV-B, the Clelia curve on eq (13) with the paper's d_j on all six channels.
duration_s: 40
seed: 0
plant: {model: eq13, rotor_inertia_kg_m2: 0.016, eq13_theta_rotor_sign: 1.0}   # paper's J_r; the printed theta-row sign diverges (sitl_mock/world/plant.py)
trajectory: {type: clelia, takeoff_s: 0}
disturbances:
  dj: {gain: 1.0}
