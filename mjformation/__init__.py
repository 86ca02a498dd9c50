"""mjformation: multi-agent formation control with obstacle avoidance in MuJoCo."""

__version__ = "0.1.0"
