"""The paper's published results (Table 5 and the sensitivity rows), for side-by-side reports.

Values are (mean, std) unless named otherwise; termination rounds also carry
the median. Point-Estimate's scenario 3 cumulative hazard is printed in the
paper as 149518.12, an obvious typo for about 14951.8; it is kept as printed.
"""

from __future__ import annotations

# (scenario, strategy) -> {"termination_round": (median, mean, std), ...}
TABLE5: dict[tuple[str, str], dict[str, tuple[float, ...]]] = {
    ("scenario1", "oracle"): {"termination_round": (6, 5.87, 0.92),
                              "cumulative_hazard": (3280.98, 930.16),
                              "cleaning_rate": (162.81, 13.34)},
    ("scenario1", "bucb"): {"termination_round": (7, 6.82, 1.03),
                            "cumulative_hazard": (3355.02, 933.25),
                            "cleaning_rate": (160.94, 14.63), "final_mae": (1.17,)},
    ("scenario1", "point_estimate"): {"termination_round": (8, 7.58, 1.57),
                                      "cumulative_hazard": (3418.55, 980.38),
                                      "cleaning_rate": (142.79, 17.55)},
    ("scenario1", "random"): {"termination_round": (10, 10.45, 1.98),
                              "cumulative_hazard": (3427.64, 953.87),
                              "cleaning_rate": (92.07, 19.61)},
    ("scenario1", "round_robin"): {"termination_round": (11, 11.16, 2.00),
                                   "cumulative_hazard": (3377.70, 919.78),
                                   "cleaning_rate": (91.17, 20.63)},
    ("scenario2", "oracle"): {"termination_round": (18, 17.86, 2.11),
                              "cumulative_hazard": (25364.91, 5020.53),
                              "cleaning_rate": (187.29, 6.15)},
    ("scenario2", "bucb"): {"termination_round": (20, 20.02, 2.33),
                            "cumulative_hazard": (26150.08, 5186.27),
                            "cleaning_rate": (187.73, 7.53), "final_mae": (0.40,)},
    ("scenario2", "point_estimate"): {"termination_round": (24, 23.62, 3.36),
                                      "cumulative_hazard": (25726.01, 5865.95),
                                      "cleaning_rate": (165.06, 16.19)},
    ("scenario2", "random"): {"termination_round": (24, 23.98, 2.75),
                              "cumulative_hazard": (25632.98, 4803.43),
                              "cleaning_rate": (134.55, 12.43)},
    ("scenario2", "round_robin"): {"termination_round": (26, 26.15, 3.22),
                                   "cumulative_hazard": (25787.71, 4930.72),
                                   "cleaning_rate": (135.11, 13.36)},
    ("scenario3", "oracle"): {"termination_round": (10, 10.45, 1.03),
                              "cumulative_hazard": (14491.85, 2412.11),
                              "cleaning_rate": (265.68, 10.01)},
    ("scenario3", "bucb"): {"termination_round": (12, 12.07, 0.99),
                            "cumulative_hazard": (14863.46, 2420.60),
                            "cleaning_rate": (260.52, 13.10), "final_mae": (0.51,)},
    ("scenario3", "point_estimate"): {"termination_round": (15, 14.70, 2.05),
                                      "cumulative_hazard": (149518.12, 2411.30),
                                      "cleaning_rate": (209.01, 16.61)},
    ("scenario3", "random"): {"termination_round": (18, 17.98, 2.85),
                              "cumulative_hazard": (15039.73, 2374.54),
                              "cleaning_rate": (142.61, 24.50)},
    ("scenario3", "round_robin"): {"termination_round": (19, 18.91, 2.77),
                                   "cumulative_hazard": (14859.73, 2429.83),
                                   "cleaning_rate": (153.71, 20.99)},
}

# BUCB mean termination round by rho_max (sensitivity analysis)
SENSITIVITY: dict[str, dict[float, float]] = {
    "scenario1": {0.0: 7.03, 0.05: 7.16, 0.10: 6.82, 0.125: 7.66, 0.15: 7.73},
    "scenario2": {0.0: 16.16, 0.05: 18.17, 0.10: 20.02, 0.125: 23.95, 0.15: 28.33},
    "scenario3": {0.0: 11.28, 0.05: 12.16, 0.10: 12.07, 0.125: 13.47, 0.15: 14.35},
}


def paper_termination(scenario: str, strategy: str, rho_max: float) -> str:
    """The paper's termination-round entry for this cell, or '' if it has none."""
    if abs(rho_max - 0.1) < 1e-12 and (scenario, strategy) in TABLE5:
        med, mean, std = TABLE5[(scenario, strategy)]["termination_round"]
        return f"{med:g} ({mean:.2f} +- {std:.2f})"
    if strategy == "bucb":
        for rho, mean in SENSITIVITY.get(scenario, {}).items():
            if abs(rho - rho_max) < 1e-12:
                return f"mean {mean:.2f}"
    return ""
