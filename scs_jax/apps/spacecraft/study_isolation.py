"""Moved: the isolation studies are `scs_jax.studies` (`roc`, `fig27`, `accel`).

Kept only for `benchmarks/low_level.py`, which imports `accel_study_model` from here;
import it from `scs_jax.studies.accel` instead, then delete this module.
"""

from ...studies.accel import accel_study_model as accel_study_model

__all__ = ["accel_study_model"]
