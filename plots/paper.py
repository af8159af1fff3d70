"""The paper's Table 1 as printed (final return over 10 seeds: the mean, and the spread it prints after
"±", which it does not name), so that a table of runs can be set beside it: "Truncated Gaussian Policy
for Debiased Continuous Control", AAAI 2025, Table 1, upper block (sigma_init = 0.5) and lower block
(sigma_init = 1.0, no Beta: its standard deviation cannot reach 1). Its tasks are the MuJoCo v4 ones
(ENV_VERSION). It states no step budget; runs are set beside it at TOTAL_TIMESTEPS, CleanRL's default,
which the presets take as its."""

from __future__ import annotations

ENV_VERSION = "v4"
TOTAL_TIMESTEPS = 1_000_000
TASKS = ("HalfCheetah", "Walker2d", "Ant", "Hopper", "Humanoid", "Swimmer", "Pusher", "Reacher")

_METHODS_05 = ("Gaussian", "CAPG", "Beta", "Logit", "TGaussian", "SA-TGaussian")
_ROWS_05 = (
    ((5165, 173.2), (5399, 101.3), (4749, 247.5), (5175, 364.3), (5216, 187.9), (5554, 115.3)),
    ((3153, 437.6), (2871, 468.3), (2622, 297.1), (3559, 430.9), (2746, 388.9), (3619, 376.2)),
    ((4001, 447.8), (4124, 419.2), (3393, 318.5), (4099, 314.4), (4164, 299.1), (3972, 452.3)),
    ((1705, 267.3), (1723, 276.4), (1448, 181.0), (1365, 158.2), (1825, 234.3), (1488, 239.6)),
    ((3059, 553.5), (3045, 622.6), (4102, 482.2), (2434, 405.2), (2074, 277.1), (3599, 577.0)),
    ((77.23, 1.49), (81.32, 0.59), (70.99, 0.64), (62.85, 0.86), (59.74, 0.57), (72.54, 0.55)),
    ((-38.20, 2.50), (-42.34, 1.68), (-48.16, 1.81), (-42.31, 2.40), (-40.91, 2.93), (-41.06, 2.92)),
    ((-6.04, 0.92), (-5.28, 0.82), (-5.03, 0.54), (-5.63, 0.61), (-4.75, 0.62), (-4.88, 0.61)),
)
_METHODS_1 = ("Gaussian", "CAPG", "Logit", "TGaussian", "SA-TGaussian")
_ROWS_1 = (
    ((1631, 26.55), (2454, 34.81), (3665, 143.4), (4508, 73.93), (4473, 89.45)),
    ((3214, 450.9), (3111, 348.4), (3227, 477.4), (2392, 379.8), (3279, 338.6)),
    ((3423, 435.9), (3760, 356.1), (3878, 356.6), (3793, 353.6), (4169, 323.6)),
    ((1502, 283.3), (1630, 201.4), (1432, 285.6), (1465, 166.5), (1462, 186.1)),
    ((2729, 390.8), (3184, 416.0), (3348, 578.6), (1856, 264.6), (2742, 926.3)),
    ((85.24, 0.60), (82.91, 0.87), (90.33, 0.61), (51.56, 0.64), (95.62, 1.38)),
    ((-49.92, 2.19), (-49.18, 2.51), (-52.26, 3.21), (-46.91, 2.63), (-45.73, 2.76)),
    ((-6.89, 0.80), (-6.45, 1.25), (-6.36, 1.23), (-4.81, 0.55), (-5.30, 0.92)),
)


def _table(methods, rows) -> dict[str, dict[str, tuple[float, float]]]:
    return {task: dict(zip(methods, row)) for task, row in zip(TASKS, rows)}


# Its columns at each sigma_init; TABLE1[sigma_init][task][method] = (mean, the spread printed after it)
METHODS = {0.5: _METHODS_05, 1.0: _METHODS_1}
TABLE1 = {0.5: _table(_METHODS_05, _ROWS_05), 1.0: _table(_METHODS_1, _ROWS_1)}
# The Norm row it prints. plots.data.minmax_normalised_means of its means gives it back to the third
# decimal but for Gaussian at sigma_init 1.0 (0.37352: the paper normalised its unrounded means).
NORM = {
    0.5: dict(zip(_METHODS_05, (0.609, 0.679, 0.311, 0.451, 0.554, 0.747))),
    1.0: dict(zip(_METHODS_1, (0.373, 0.604, 0.549, 0.435, 0.812))),
}


def means(sigma_init: float) -> dict[str, dict[str, float]]:
    """{task: {method: mean}} of the paper's table at sigma_init (KeyError if it has none)."""
    return {t: {m: v[0] for m, v in row.items()} for t, row in TABLE1[sigma_init].items()}
