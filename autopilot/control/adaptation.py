"""LMA adaptation of γ1, γ2 (Remark 1, as docs/DESIGN.md §4.8 reads it).

Per channel c the cost is taken over the last q samples of the sliding variable ζ = s,
through its window mean: E = ½ q ζ̄². A higher γ can remove a persistent sliding error
(the signature of model mismatch: a payload, lost thrust) but not zero-mean estimate
noise, which it would only amplify; the mean keeps the first and drops the second (a
lag-1 product Σ s_{j−1} s_j would not: estimator noise is correlated over tens of ms).
The discrete sliding dynamics s_j = s_{j−1} − Δt (e + γ s_{j−1} + Λ sat) + … give the
Jacobian ∂ζ̄/∂γ = −Δt s̄_prev (s̄_prev: mean of the samples one step earlier). With
Jacobian and residual scaled by the channel's sliding-variable scale s_n (so λ is
dimensionless, as eq. 47's λ = 0.1) the Levenberg-Marquardt step that lowers E is

    Δγ = s̄_prev s̄ / (s̄_prev² + λ s_n²)

and the gain moves as γ ← Π[γmin, γmax](γ + Δt (ρ Δγ − κ (γ − γ_nom))): rate ρ, leakage κ
toward the nominal gain so γ cannot ratchet up forever. While the gate is shut (on the
ground, rotors saturated, a bad input, or |s| beyond s_gate in the reaching phase) only
the leakage acts.
"""
from __future__ import annotations

import numpy as np

from autopilot.control.gains import (
    G_GAMMA0,
    G_GAMMA_MAX,
    G_GAMMA_MIN,
    G_LMA_LAMBDA,
    G_LMA_LEAK,
    G_LMA_RATE,
    G_LMA_WINDOW,
    G_S_GATE,
    G_S_NORM,
)
from octo_core.jit import kernel


@kernel
def lma_update(gam: np.ndarray, s_now: np.ndarray, hist: np.ndarray, n_hist: int,
               gains: np.ndarray, dt: float, gate_open: bool) -> int:
    """Push s_now into the history `hist` (6×q, newest last) and adapt γ in place; returns the new count."""
    q = hist.shape[1]
    for c in range(6):
        for j in range(q - 1):
            hist[c, j] = hist[c, j + 1]
        hist[c, q - 1] = s_now[c]
    n_hist = min(n_hist + 1, q)
    window = min(int(gains[G_LMA_WINDOW]), q, n_hist)
    rate, leak, lam = gains[G_LMA_RATE], gains[G_LMA_LEAK], gains[G_LMA_LAMBDA]
    for c in range(6):
        g0 = gains[G_GAMMA0 + c]
        step = 0.0
        if gate_open and window >= 2 and abs(s_now[c]) < gains[G_S_GATE + c]:
            sn2 = gains[G_S_NORM + c] ** 2
            mean_now = 0.0
            mean_prev = 0.0
            for j in range(q - window + 1, q):
                mean_now += hist[c, j]
                mean_prev += hist[c, j - 1]
            mean_now /= window - 1
            mean_prev /= window - 1
            step = rate * mean_prev * mean_now / (mean_prev * mean_prev + lam * sn2)
        g = gam[c] + dt * (step - leak * (gam[c] - g0))
        gam[c] = min(max(g, gains[G_GAMMA_MIN + c]), gains[G_GAMMA_MAX + c])
    return n_hist
