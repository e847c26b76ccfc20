"""OMRON SINIC X's F/T filter and zeroing, as their ROS node runs them (rig profile `ft.filter = omron`).

omron-sinicx/ur_python_utilities `ur_control/scripts/ft_filter.py` keeps the last 10 raw samples
and, at every new sample, runs a 2nd-order 10 Hz Butterworth (designed for 500 Hz) with
`scipy.signal.lfilter` over the whole 10-sample window, keeping the filter state from the last call,
and publishes the window's last output minus a zeroing offset (its `zero_ftsensor`: one filtered
sample; `FollowerController` does that zeroing, for either filter). Filtering 10 samples per sample
advances the state ten times as fast as the sampling, so the filter passes far more than its
nominal 10 Hz (gain ~0.95 at 10 Hz, ~10 ms delay, against 0.71 and ~24 ms for the Butterworth run
once per sample).

The window pass is linear in (state, window), so it is precomputed once as a (3, 12) matrix from
scipy's own lfilter: one small product per sample, equal to lfilter to rounding (tests/test_rig.py).
Until the window is full the node publishes nothing; the controller then sees zero.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, lfilter, lfilter_zi

from core.timing import CONTROL_RATE_HZ

WINDOW = 10  # ft_filter.py data_window


class OmronFtFilter:
    """One 6-D wrench sample in, the filtered and zeroed wrench out."""

    def __init__(self, cutoff_hz: float = 10.0, rate_hz: float = CONTROL_RATE_HZ, order: int = 2, window: int = WINDOW) -> None:
        b, a = butter(order, cutoff_hz / (0.5 * rate_hz), btype="low", analog=False)
        self.b, self.a = b, a
        self.order = order
        self.window = window
        n_state = len(lfilter_zi(b, a))
        # Columns: state z (n_state), then window samples oldest..newest; rows: last output, new state.
        basis = np.zeros((1 + n_state, n_state + window))
        for j in range(n_state + window):
            zi = np.zeros(n_state)
            x = np.zeros(window)
            if j < n_state:
                zi[j] = 1.0
            else:
                x[j - n_state] = 1.0
            y, zf = lfilter(b, a, x, zi=zi)
            basis[0, j] = y[-1]
            basis[1:, j] = zf
        self._map = basis
        self._stack = np.zeros((n_state + window, 6))  # [z; window]
        self._count = 0

    def reset(self, wrench: np.ndarray | None = None) -> None:
        """Restart the node: empty window, zero state (lfiltic with no history)."""
        self._stack[:] = 0.0
        self._count = 0

    def __call__(self, wrench: np.ndarray) -> np.ndarray:
        st = self._stack
        n_state = st.shape[0] - self.window
        st[n_state:-1] = st[n_state + 1 :]
        st[-1] = wrench
        self._count += 1
        if self._count < self.window:
            return np.zeros(6)
        out = self._map @ st
        st[:n_state] = out[1:]
        return out[0]
