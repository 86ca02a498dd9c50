"""The thesis' published results (its stored result files; ../shared/spec/thesis.md).

Keyed by (obstacles, trajectory, controller row name): (time [s], units travelled, energy).
These are the *reference* column of ``compare --preset thesis``; our column always comes from
a run. Rows marked random used MATLAB's rand (LQR start) or velocity noise (MPC), so they can
only be matched statistically.
"""

from __future__ import annotations

THESIS: dict[tuple[str, str, str], tuple[float, float, float]] = {
    ("none", "straight", "LQR"): (0.80, 140.41, 20.20),
    ("none", "wave", "LQR"): (0.76, 169.70, 40.30),
    ("none", "shifting_wave", "LQR"): (0.76, 274.64, 144.82),
    ("none", "straight", "CLF-CBF"): (5.51, 134.91, 87.62),
    ("none", "wave", "CLF-CBF"): (6.07, 200.02, 203.60),
    ("none", "shifting_wave", "CLF-CBF"): (18.49, 234.68, 759.97),
    ("none", "straight", "MPC h=1"): (7.68, 132.60, 13.03),
    ("none", "wave", "MPC h=1"): (7.51, 167.58, 87.32),
    ("none", "shifting_wave", "MPC h=1"): (7.00, 201.24, 124.74),
    ("none", "straight", "MPC h=10"): (16.13, 138.19, 38.98),
    ("none", "wave", "MPC h=10"): (12.08, 205.49, 141.00),
    ("none", "shifting_wave", "MPC h=10"): (11.62, 246.90, 225.19),
    ("one", "wave", "CLF-CBF"): (25.12, 193.12, 230.62),
    ("one", "shifting_wave", "CLF-CBF"): (8.58, 230.69, 795.50),
    ("one", "wave", "MPC h=1"): (18.07, 165.18, 124.06),
    ("one", "shifting_wave", "MPC h=1"): (22.36, 197.33, 238.64),
    ("one", "wave", "MPC h=10"): (48.38, 213.17, 209.71),
    ("one", "shifting_wave", "MPC h=10"): (61.18, 245.51, 260.34),
    ("many", "wave", "CLF-CBF"): (16.86, 188.34, 254.08),
    ("many", "shifting_wave", "CLF-CBF"): (17.02, 225.30, 812.98),
    ("many", "wave", "MPC h=1"): (50.43, 162.32, 209.53),
    ("many", "shifting_wave", "MPC h=1"): (48.26, 195.18, 304.80),
    ("many", "wave", "MPC h=10"): (215.99, 211.82, 234.98),
    ("many", "shifting_wave", "MPC h=10"): (201.09, 242.14, 269.20),
}

# Rows whose thesis run was random (LQR: random start; MPC: velocity noise): 10 % target.
RANDOM_ROWS = ("LQR", "MPC h=1", "MPC h=10")

# Second draws of a random row printed in the thesis text, beside the stored file's one
# (same keys; (section, units travelled, energy)). Section 4.3.2.A (wave, many obstacles,
# MPC h = 1) prints 162.34 / 187.48, while the stored file has 162.32 / 209.53 (which the text
# prints under 4.3.2.B, "shifting wave", with a wave distance): one configuration, two noise
# draws 11 % apart in energy. Reported beside the row (note); the target is read on the
# stored file's draw.
THESIS_TEXT_DRAWS: dict[tuple[str, str, str], tuple[str, float, float]] = {
    ("many", "wave", "MPC h=1"): ("4.3.2.A", 162.34, 187.48),
}
