name: large_setpoints
description: Sec IV-A on eq (13) (consistent theta-row sign), one setpoint from the origin; companion paper large-setpoints flies all four.
duration_s: 30
seed: 0
plant: {model: eq13, rotor_inertia_kg_m2: 0.016, eq13_theta_rotor_sign: 1.0}   # paper's J_r; the printed theta-row sign diverges (sitl_mock/world/plant.py)
trajectory: {type: setpoint, p_enu_m: [15, 10, 20], yaw_enu_rad: 1.5707963267948966}   # the hardest of Sec IV-A (yaw pi/2)
