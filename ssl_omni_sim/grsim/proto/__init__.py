"""The SSL protocols' messages the grSim bridge speaks: definitions and generated modules."""
