"""Simulation constants of the MuJoCo gait14dof22musc model that are choices, not reference numbers.

Each one approximates a part of the original (OpenSim 4.6, Thelen 2003 muscles, Hunt-Crossley contact, coordinate
limit forces) that MuJoCo has no exact counterpart for; ``benchmarks/model_fidelity.py`` reports how close each gets.
"""

from __future__ import annotations

import numpy as np

# --- integration: the env holds each action for 0.01 s = round(0.01 / TIMESTEP) physics steps -------------------
TIMESTEP = 0.005
INTEGRATOR = "implicitfast"
CONE = "pyramidal"

# --- contact (Hunt-Crossley in the original; MuJoCo soft constraints here, tuned in benchmarks/model_fidelity.py) --
FRICTION = 0.8
SOLREF_HEEL = (-20000.0, -300.0)
SOLIMP_HEEL = (0.5, 0.95, 0.03, 0.5, 2.0)
SOLREF_TOE = (-20000.0, -300.0)
SOLIMP_TOE = (0.5, 0.95, 0.03, 0.5, 2.0)

# --- knee translation equality constraints ---------------------------------------------------------------------
EQ_SOL = 'solref="0.01 1"'

# --- coordinate limit forces: K * step(x / 10 deg) * x, as three deadband springs (one with negative stiffness) ----
LIMIT_STIFFNESS = 20.0 * 180.0 / np.pi  # N m / rad (20 N m / deg)
LIMIT_DAMPING = 0.25 * 180.0 / np.pi  # N m s / rad (0.25 N m s / deg)
LIMIT_OFFSETS_DEG = (2.22, 4.43, 8.78)


def limit_spring_fractions(offsets_deg=LIMIT_OFFSETS_DEG, transition_deg: float = 10.0) -> np.ndarray:
    """Stiffness fractions k_i of deadband springs sum_i k_i K (x - d_i)+ fitting K S(x / transition) x on [0, 25 deg].

    Constrained so that sum k_i = 1 and sum k_i d_i = 0: beyond the transition the torque equals K x exactly.
    """
    x = np.linspace(0.0, 25.0, 501)
    s = np.clip(x / transition_deg, 0.0, 1.0)
    target = (10 * s**3 - 15 * s**4 + 6 * s**5) * x
    d = np.asarray(offsets_deg, dtype=float)
    a = np.maximum(x[:, None] - d[None, :], 0.0)
    c = np.stack([np.ones_like(d), d])
    kkt = np.block([[a.T @ a, c.T], [c, np.zeros((2, 2))]])
    return np.linalg.solve(kkt, np.r_[a.T @ target, 1.0, 0.0])[: len(d)]


# --- muscles ----------------------------------------------------------------------------------------------------
MUSCLE_TIMECONST = (0.01, 0.04)  # activation / deactivation (same law as Thelen / Millard: tau * (0.5 + 1.5 a))
# normalised-length operating range that maps MuJoCo's lengthrange onto L0 = lopt (any range gives the same curves)
MUSCLE_RANGE = (0.4, 1.6)
# MuJoCo active force-length bump fitted to Thelen's exp(-(l - 1)^2 / 0.45) on l in [0.4, 1.6]
MUSCLE_LMIN = 0.0
MUSCLE_LMAX = 2.08
MUSCLE_FVMAX = 1.4  # Thelen's Flen
# quadriceps insertion (moving point in the original, a function of knee angle): a fixed tibia point (OpenSim
# tibia frame x, y) plus a cylinder on the femur around which rect_fem and vasti wrap in flexion (centre in the
# femur frame x, y; radius), fitted to the original's length and knee moment arm over -110..10 deg
KNEE_WRAP_CENTER = (-0.00364, -0.38216)
KNEE_WRAP_RADIUS = 0.02
QUAD_INSERTION = {"rect_fem": (0.04456, -0.00146), "vasti": (0.04225, 0.01150)}
# activation at which each muscle's effective slack length matches the Thelen equilibrium fibre length
EQUILIBRIUM_ACTIVATION = 0.05
