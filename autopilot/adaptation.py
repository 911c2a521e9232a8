"""LMA adaptation of γ1, γ2 (Remark 1, as PAPER_NOTES "LMA" settles it).

Per channel c, over the last q samples of the sliding variable ζ = s: the discrete sliding
dynamics s_j = s_{j−1} − Δt (e + γ s_{j−1} + Λ sat) + … give ∂s_j/∂γ = −Δt s_{j−1}. With
the Jacobian and residual scaled by the channel's sliding-variable scale s_n (so λ is
dimensionless, as eq. 47's λ = 0.1), the Levenberg-Marquardt step that lowers
E = ½ Σ ζ² is

    Δγ = Σ s_{j−1} s_j / (Σ s_{j−1}² + λ s_n²)

(white noise averages out of the numerator). The gain moves as
γ ← Π[γmin, γmax](γ + Δt (ρ Δγ − κ (γ − γ_nom))): rate ρ, leakage κ toward the nominal
gain so γ cannot ratchet up forever. While the gate is shut (on the ground, rotors
saturated, a bad input, or |s| beyond s_gate in the reaching phase) only the leakage acts.
"""
from __future__ import annotations

import numpy as np

from autopilot.gains import (G_GAMMA0, G_GAMMA_MAX, G_GAMMA_MIN, G_LMA_LAMBDA, G_LMA_LEAK,
                             G_LMA_RATE, G_LMA_WINDOW, G_S_GATE, G_S_NORM)
from autopilot.jit import kernel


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
            num = 0.0
            den = lam * sn2
            for j in range(q - window + 1, q):
                num += hist[c, j - 1] * hist[c, j]
                den += hist[c, j - 1] * hist[c, j - 1]
            step = rate * num / den
        g = gam[c] + dt * (step - leak * (gam[c] - g0))
        gam[c] = min(max(g, gains[G_GAMMA_MIN + c]), gains[G_GAMMA_MAX + c])
    return n_hist
