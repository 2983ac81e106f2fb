"""
The plant's integrators (see ``docs/plant_numerics.md``).

:class:`~ssl_omni_sim.plant.integrators.exact.ExactIntegrator`: the per-mode exact zero-order
hold with its proven fast step, for sums of effects linear in every mode.
:class:`~ssl_omni_sim.plant.integrators.general.GeneralIntegrator`: integrating-factor RK4 on
fixed sub-steps, for any sum.
"""
