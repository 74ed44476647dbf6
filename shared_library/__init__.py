"""The task library and hierarchy that many foragers share."""
