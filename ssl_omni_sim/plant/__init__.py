"""plant layer."""
