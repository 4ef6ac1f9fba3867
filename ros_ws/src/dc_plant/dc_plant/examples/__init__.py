"""Example user plant models: loaded as ``model: 'dc_plant.examples.<module>:<Class>'``."""
