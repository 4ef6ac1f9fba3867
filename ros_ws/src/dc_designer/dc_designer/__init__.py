"""dc_designer package."""
