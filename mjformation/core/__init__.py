"""The bottom layer: value types, configuration dataclasses, the trajectory record, errors,
parameter checks and package paths. It imports nothing else from mjformation."""
