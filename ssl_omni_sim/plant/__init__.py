"""
Plant layer: the simulated robot (no ROS).

:mod:`~ssl_omni_sim.plant.omni_plant` (``OmniPlant``, the public API) integrates a sum of
effects (:mod:`~ssl_omni_sim.plant.effects`) on a state layout
(:mod:`~ssl_omni_sim.plant.layout`) with one of three integrators
(:mod:`~ssl_omni_sim.plant.integrators`). See ``docs/plant_numerics.md``.
"""
