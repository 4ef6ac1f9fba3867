"""dc_common: the contract, the gain wire format, validation, parameters and the node runtime."""
