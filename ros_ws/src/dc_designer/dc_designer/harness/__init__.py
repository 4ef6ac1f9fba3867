"""Processes that start, watch and measure the live loop from outside it (DDS and JSON)."""
