# A typical real SSL layout: front wheels at +-60 deg, rear wheels at +-135 deg from the
# front (grSim's default is 60, 135, 225, 300). Robot, motor and wheel values as the
# defaults of MODEL_NOTES.md. SI units.
/**:
  ros__parameters:
    robot:
      mass: 2.5                 # m [kg]; SSL teams report 2.2-2.7 kg
      inertia: 0.008            # I_cm [kg*m^2]; teams estimate 0.0074-0.0084
      com_offset: [0.0, 0.0]    # [x_cm, y_cm] [m] (eq. 11)
      wheel_angles_deg: [60.0, 135.0, 225.0, 300.0]  # alpha_i [deg], wheel 1 front left
      wheel_betas_deg: [0.0, 0.0, 0.0, 0.0]          # beta_i [deg]: axes meet at the centre
      wheel_distance: 0.080     # l [m]; teams use 0.076-0.083 m
      wheel_radius: 0.028       # r [m]; teams use 0.025-0.030 m
    motor:                      # maxon EC 45 flat 50 W, 24 V (maxon catalog)
      torque_constant: 0.0360   # K [N*m/A], maxon catalog
      resistance: 0.942         # R [ohm], maxon catalog
      rotor_inertia: 1.35e-5    # J_m [kg*m^2], maxon catalog
      viscous_friction: 7.0e-6  # B_m [N*m*s/rad], estimate
      gear_ratio: 3.5           # N
      gear_efficiency: 0.9      # eta, estimate
      max_current: 5.0          # [A] per motor, driver limit (estimate)
      supply_voltage: 24.0      # [V], 6S LiPo
    wheel:
      inertia: 2.0e-5           # J_w [kg*m^2], estimate
      viscous_friction: 5.0e-5  # B_w [N*m*s/rad], estimate
