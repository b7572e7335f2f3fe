"""scs_jax: batch fault diagnosis by Stochastic Constraint Suspension (Rossi 2012), in JAX."""
