"""The CBF safety filter: wraps any controller, or a caller's command, so every command
keeps the agents off the obstacles and each other (see :mod:`.params`)."""

from mjformation.controllers.safety.params import (
    FILTERS,
    SPEED_LIMITS,
    SafetyFilterParams,
    check_safety_params,
)

__all__ = ["FILTERS", "SPEED_LIMITS", "SafetyFilterParams", "check_safety_params"]
