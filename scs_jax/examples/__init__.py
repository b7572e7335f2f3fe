"""Small models: the thesis's adder-and-gains example (Figs. 4–7)."""

from .adder_gains import adder_gains as adder_gains
from .adder_gains import adder_gains_readings as adder_gains_readings
