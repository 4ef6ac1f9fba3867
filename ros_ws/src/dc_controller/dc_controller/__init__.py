"""dc_controller package."""
