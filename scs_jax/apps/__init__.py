"""Applications of scs_jax: simulators and constraint models of real systems."""
