"""The wrist force/torque sensor as a real one reports: filtered, noisy, drifting.

A strain-gauge wrist sensor samples its gauges far faster than it reports and low-pass
filters them before it does (commercial units let the user set the filter; Epson's
Force Guide takes a time constant of 2 ms to 5 s, default 10 ms, about 16 Hz). Reading MuJoCo's
site force at the 40 Hz report rate instead would alias every 500 Hz contact and
controller transient into the samples. So the sensor here filters the physics signal
at every 2 ms step with a second-order Butterworth low-pass (15 Hz cutoff, below the
20 Hz Nyquist frequency of the 40 Hz stream), then adds white noise and a random-walk
bias at the output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CUTOFF_HZ = 15.0


@dataclass
class FtNoise:
    """Output noise: white noise plus a slowly drifting bias (random walk)."""

    force_sigma: float = 0.08  # N
    torque_sigma: float = 0.004  # N m
    force_drift: float = 0.02  # N per sqrt(s)
    torque_drift: float = 0.001  # N m per sqrt(s)


class Butterworth2:
    """Second-order Butterworth low-pass (bilinear transform, pre-warped), per channel."""

    def __init__(self, cutoff_hz: float, rate_hz: float, channels: int):
        k = np.tan(np.pi * cutoff_hz / rate_hz)
        q = 1 / np.sqrt(2.0)
        norm = 1 / (1 + k / q + k * k)
        self.b = (float(k * k * norm), float(2 * k * k * norm), float(k * k * norm))
        self.a = (float(2 * (k * k - 1) * norm), float((1 - k / q + k * k) * norm))
        # the last two inputs and outputs, newest first (swapped, not copied: once per step)
        self.x0, self.x1 = np.zeros(channels), np.zeros(channels)
        self.y0, self.y1 = np.zeros(channels), np.zeros(channels)

    def reset(self, value: np.ndarray) -> None:
        """Start at rest on `value` (no start-up transient)."""
        for state in (self.x0, self.x1, self.y0, self.y1):
            state[:] = value

    def __call__(self, x: np.ndarray) -> np.ndarray:
        (b0, b1, b2), (a0, a1) = self.b, self.a
        y = b0 * x + b1 * self.x0 + b2 * self.x1 - a0 * self.y0 - a1 * self.y1
        self.x1, self.x0 = self.x0, np.array(x, float)
        self.y1, self.y0 = self.y0, y
        return y


class FtSensor:
    """Feed the physical wrench every physics step; read what the sensor reports."""

    def __init__(
        self,
        rng: np.random.Generator,
        step_s: float,
        noise: FtNoise | None = None,
        cutoff_hz: float | None = CUTOFF_HZ,
    ):
        self.rng = rng
        self.step_s = step_s
        self.noise = noise or FtNoise()
        self.filter = Butterworth2(cutoff_hz, 1 / step_s, 6) if cutoff_hz else None
        self.filtered = np.zeros(6)
        self.bias = np.concatenate([rng.normal(0, 0.3, 3), rng.normal(0, 0.015, 3)])
        n = self.noise
        self._drift = np.array([n.force_drift] * 3 + [n.torque_drift] * 3)
        self._sqrt_step = np.sqrt(step_s)

    def start(self, wrench: np.ndarray) -> None:
        self.filtered = np.asarray(wrench, float).copy()
        if self.filter is not None:
            self.filter.reset(self.filtered)

    def step(self, wrench: np.ndarray) -> None:
        """One physics step: filter the physical wrench, let the bias wander."""
        w = np.asarray(wrench, float)
        self.filtered = self.filter(w) if self.filter is not None else w.copy()
        self.bias += self.rng.normal(0, 1, 6) * self._drift * self._sqrt_step

    def read(self) -> tuple[np.ndarray, np.ndarray]:
        """Force, torque as reported: filtered signal + bias + white noise."""
        n = self.noise
        sigma = np.array([n.force_sigma] * 3 + [n.torque_sigma] * 3)
        out = self.filtered + self.bias + self.rng.normal(0, 1, 6) * sigma
        return out[:3], out[3:]

    def tare(self) -> None:
        """Zero the offset on what it reads now, as a driver's tare does."""
        self.bias = -self.filtered.copy()
