"""dc_plant package."""
