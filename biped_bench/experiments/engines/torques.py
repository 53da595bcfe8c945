"""The one open-loop torque generator of the engines group: check's replay, speed's episodes,
conformance's contact-free motion and determinism, accuracy's contact-free motion and speed.

Each caller's sequence is this function with its own parameters (bit for bit what each wrote
by hand before): gait-like sines (hips in antiphase at 1.2 Hz, knees at 2.4 Hz) plus seeded
normal noise, clipped or not, scaled to newtons metre.
"""

from __future__ import annotations

import numpy as np

CONTROL_DT_S = 0.02  # one value per 50 Hz control step


def open_loop_torques(n_steps: int, seed: int = 0, scale_nm: float = 1.0, *, hip: float = 0.35,
                      knee: float = 0.2, knee_bias: float = 0.3, knee_phase_rad: float = 0.0,
                      noise: float = 0.05, clip: float | None = 1.0) -> np.ndarray:
    """Torques (N m), (n_steps, 4) in the order hipR, hipL, kneeR, kneeL, one row per control step.

    ``hip`` sin(2 pi 1.2 t) on the right hip and its negative on the left; ``knee_bias`` +-
    ``knee`` sin(2 pi 2.4 t + ``knee_phase_rad``) on the knees; plus ``noise`` times seeded
    standard normals; clipped to +-``clip`` (None: not clipped), then times ``scale_nm``.
    The defaults are check's gait sequence, which keeps the walker up for a few seconds.
    """
    t = np.arange(n_steps) * CONTROL_DT_S
    rng = np.random.default_rng(seed)
    hips = hip * np.sin(2 * np.pi * 1.2 * t)
    knees = knee * np.sin(2 * np.pi * 2.4 * t + knee_phase_rad)
    a = np.stack([hips, -hips, knee_bias + knees, knee_bias - knees], axis=1)
    a = a + noise * rng.standard_normal(a.shape)
    if clip is not None:
        a = np.clip(a, -clip, clip)
    return a * scale_nm


def noise_torques(n_steps: int, seed: int, scale_nm: float) -> np.ndarray:
    """Seeded normal torques (N m), (n_steps, 4), of standard deviation ``scale_nm``: no sines."""
    return open_loop_torques(n_steps, seed, scale_nm, hip=0.0, knee=0.0, knee_bias=0.0, noise=1.0, clip=None)
