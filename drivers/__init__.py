"""Bench drivers: function generators, relay, ADXL345, their simulated back-ends, and the quench."""
