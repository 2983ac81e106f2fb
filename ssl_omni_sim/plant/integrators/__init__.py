"""
The plant's integrators (see ``docs/plant_numerics.md``).

:class:`~ssl_omni_sim.plant.integrators.exact.ExactIntegrator`: the per-mode exact zero-order
hold with its proven fast step, for sums of effects linear in every mode.
:class:`~ssl_omni_sim.plant.integrators.general.GeneralIntegrator`: integrating-factor RK4 on
fixed sub-steps, for any sum on the wheel states.
:class:`~ssl_omni_sim.plant.integrators.rosenbrock.RosenbrockIntegrator`: ROS2, linearly
implicit on adaptive sub-steps, for stiff sums and any other;
:class:`~ssl_omni_sim.plant.integrators.traction_kernel.TractionKernel`: the same method on
``traction``'s fused law, compiled with numba (the plant's integrator for ``traction``).
"""
