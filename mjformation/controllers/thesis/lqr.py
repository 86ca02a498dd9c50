"""The thesis' LQR exactly as written.

Its plant per axis is A = [[1, 1], [0, 1]], B = [[0], [1]] (a unit time step without the
dt^2 / 2 term, whatever the control period); the linear plant integrates that model. Weights
Q = 1000 I, R = I; the reference velocity is the thesis' per-step velocity (the time-base
mismatch reproduced, docs/thesis.md); no feed-forward and no clipping.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mjformation.controllers.lqr import LqrController, LqrDesign
from mjformation.controllers.thesis.plant import ThesisPlant
from mjformation.core.types import AgentModel, ControlSetup

THESIS_A_AXIS = np.array([[1.0, 1.0], [0.0, 1.0]])
THESIS_B_AXIS = np.array([[0.0], [1.0]])
THESIS_Q, THESIS_R = 1000.0, 1.0


@dataclass(frozen=True)
class LqrThesisParams:
    """No parameters: the thesis fixed them all."""


class LqrThesisController(ThesisPlant, LqrController):
    name = "lqr_thesis"
    Params = LqrThesisParams

    def validate_params(self) -> None:
        """Nothing to check."""

    def thesis_plant_model(self, model: AgentModel) -> AgentModel:
        return model.with_axis_model(THESIS_A_AXIS, THESIS_B_AXIS)

    def design(self, setup: ControlSetup) -> LqrDesign:
        return LqrDesign(self.thesis_plant_model(setup.model), THESIS_Q, THESIS_R,
                         feedforward=False, clip=False, velocity_scale=setup.time_unit)
