"""The designer node: its parameters, its solver process and the node itself."""
