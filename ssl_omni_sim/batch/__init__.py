"""Many robots at once: the ``seed`` plant, the controllers and the closed loop over a batch."""
