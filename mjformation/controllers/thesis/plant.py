"""The thesis' plant: a thesis-faithful controller also fixes the plant it was run on.

The thesis integrated its own discrete models, which are not always the exact
zero-order-hold map of the scenario (its LQR plant drops the dt^2 / 2 term; its MPC adds a
velocity disturbance chosen in its pre-run). A controller that mixes in :class:`ThesisPlant`
tells the *linear* plant which per-agent model to integrate and how much velocity noise to
add; the MuJoCo plant is never changed (it is the physics).
"""

from __future__ import annotations

from mjformation.core.types import AgentModel


class ThesisPlant:
    """Mix-in for thesis variants; the simulation asks it after the controller's reset."""

    def thesis_plant_model(self, model: AgentModel) -> AgentModel:
        """The model the linear plant integrates (default: the controller's own, exact)."""
        return model

    def thesis_velocity_noise(self) -> float | None:
        """Half-width [units/s] of the thesis' velocity disturbance (None: the scenario's)."""
        return None
