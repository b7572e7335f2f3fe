"""Consistency modes: how a suspension is checked (`diagnose(..., mode=...)`)."""

from ._base import AbstractMode as AbstractMode
from ._base import Detection as Detection
from ._base import NodeStats as NodeStats
from ._base import threshold_table as threshold_table
from .global_ import GlobalParity as GlobalParity
from .one_pass import OnePass as OnePass
