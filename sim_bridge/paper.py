"""The paper's published figures, as printed (Tables 2-4, IAE of eq. (49)), for comparison only."""
from __future__ import annotations

__all__ = ["PAPER_IAE", "EXPERIMENT_OF_TABLE"]

PAPER_IAE = {
    2: {"PID": {"x": 0.7843, "y": 0.6672, "z": 0.3901, "psi": 0.0868},
        "ADRC": {"x": 0.7138, "y": 0.7138, "z": 0.7138, "psi": 0.0394},
        "ADRC-GPC": {"x": 0.4367, "y": 0.4367, "z": 0.4367, "psi": 0.0112}},
    3: {"PID": {"x": 0.8232, "y": 0.7370, "z": 0.8193, "psi": 0.1084},
        "ADRC": {"x": 0.7147, "y": 0.7143, "z": 0.7343, "psi": 0.0489},
        "ADRC-GPC": {"x": 0.4391, "y": 0.4413, "z": 0.4423, "psi": 0.0244}},
    4: {"PID": {"x": 1.8017, "y": 2.2583, "z": 1.9715, "psi": 0.5060},
        "ADRC": {"x": 3.6564, "y": 4.0715, "z": 0.7791, "psi": 0.2251},
        "ADRC-GPC": {"x": 2.2631, "y": 2.5466, "z": 0.4960, "psi": 0.2330}},
}

EXPERIMENT_OF_TABLE = {2: "setpoint", 3: "disturbance", 4: "circle"}
