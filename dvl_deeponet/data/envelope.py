"""What a trained estimator's training saw, so that inference can tell an input unlike it from one like it.

A network is scored on inputs like its training inputs; on others it extrapolates and says nothing of it. The
training trajectories fix four things an inference input can leave:

- the DVL epoch spacing t_k - t_{k-1} (A-KIT: 1.0025 s on every trajectory);
- the time since a trajectory's first epoch, which DeepONet's trunk reads (eq. 18; A-KIT: up to 399 s);
- the beam patterns: which beams each epoch measured (variants I and II: all four; III: all four, or 1-2 missing
  every second epoch) and the longest run of consecutive epochs with a beam missing;
- the IMU rate, samples per second within a DVL interval (A-KIT: 100 Hz).

`Envelope.fit` records them from the training inputs (the data module, into the checkpoint); `Envelope.outside`
finds the first epoch of an input that leaves them and says how, in words. Spacing, span and IMU rate are held to the
training range within a relative TOLERANCE: a vehicle's DVL and IMU clocks jitter, and half again of what training
saw is still the same kind of interval mean, while a 10 s spacing, an hour's gap or a day's span is not.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np

TOLERANCE = 0.5  # relative: spacing, span and IMU rate within [min / 1.5, max * 1.5] of training's
BEAMS = 4
ALL_BEAMS = (1 << BEAMS) - 1  # the pattern of an epoch that measured every beam


def patterns_of(mask: np.ndarray) -> np.ndarray:
    """Each epoch's beam pattern as an int: bit i set where beam i + 1 was measured (15: all four).

    Args:
        mask: beam availability (N, 4), > 0 where measured.

    Returns:
        (N,) ints in 0..15.
    """
    return (np.asarray(mask) > 0).astype(int) @ (1 << np.arange(BEAMS))


def shown_pattern(pattern: int) -> str:
    """A pattern as the beams it measured, e.g. 'beams 1, 3, 4'.

    Args:
        pattern: a beam pattern (`patterns_of`).

    Returns:
        'beam 2', 'beams 1, 3, 4', or 'beam none'.
    """
    beams = [str(i + 1) for i in range(BEAMS) if pattern >> i & 1]
    return f"beam{'s' if len(beams) > 1 else ''} {', '.join(beams) or 'none'}"


def partial_runs(mask: np.ndarray) -> np.ndarray:
    """At each epoch, how many consecutive epochs up to it had at least one beam missing.

    Args:
        mask: beam availability (N, 4), > 0 where measured.

    Returns:
        (N,) ints; 0 where all four were measured.
    """
    runs = np.zeros(len(mask), dtype=int)
    for k, partial in enumerate(patterns_of(mask) != ALL_BEAMS):
        runs[k] = runs[k - 1] + 1 if partial and k else int(partial)
    return runs


@dataclass(frozen=True)
class Envelope:
    """The ranges of the training inputs (see the module's docstring); a checkpoint holds it as `state()`.

    Args:
        spacing_s: (min, max) DVL epoch spacing t_k - t_{k-1} in training, s.
        span_s: the longest time since a training trajectory's first epoch, s.
        imu_rate_hz: (min, max) IMU samples per second within a DVL interval in training, Hz.
        patterns: the beam patterns training had (`patterns_of`), sorted.
        partial_run: the longest run of consecutive epochs with a beam missing in training.
    """

    spacing_s: tuple[float, float]
    span_s: float
    imu_rate_hz: tuple[float, float]
    patterns: tuple[int, ...]
    partial_run: int

    @classmethod
    def fit(cls, inputs: Sequence[dict[str, np.ndarray]], imu_times: Iterable[np.ndarray]) -> Envelope:
        """The envelope of the training trajectories.

        Args:
            inputs: each training trajectory's epoch inputs, with t (s) and mask (N, 4) (data.inputs.epoch_inputs).
            imu_times: the times of each one's IMU samples (s), in the same order.

        Returns:
            The Envelope of their spacing, span, IMU rate, beam patterns and longest partial run.
        """
        spacing = np.concatenate([np.diff(x["t"]) for x in inputs])
        rates = []
        for x, imu_t in zip(inputs, imu_times, strict=True):
            counts = np.diff(np.searchsorted(imu_t, x["t"], side="right"))  # samples in (t_{k-1}, t_k]
            rates.append(counts / np.diff(x["t"]))
        rate = np.concatenate(rates)
        patterns = sorted({int(p) for x in inputs for p in patterns_of(x["mask"])})
        return cls((float(spacing.min()), float(spacing.max())), max(float(x["t"][-1] - x["t"][0]) for x in inputs),
                   (float(rate.min()), float(rate.max())), tuple(patterns),
                   max(int(partial_runs(x["mask"]).max(initial=0)) for x in inputs))

    @cached_property
    def had(self) -> np.ndarray:
        """had[p]: whether training had beam pattern p (a lookup table: np.isin would slow every stream step)."""
        had = np.zeros(ALL_BEAMS + 1, dtype=bool)
        had[list(self.patterns)] = True
        return had

    def state(self) -> dict:
        """The envelope as plain numbers and lists, what a weights-only checkpoint may hold.

        Returns:
            {field: value}, tuples as lists.
        """
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_state(cls, state: dict | None) -> Envelope | None:
        """The envelope a checkpoint holds.

        Args:
            state: what `state()` gave; None or empty: a checkpoint without one (a model-based run's).

        Returns:
            The Envelope, or None.
        """
        if not state:
            return None
        return cls(tuple(state["spacing_s"]), float(state["span_s"]), tuple(state["imu_rate_hz"]),
                   tuple(int(p) for p in state["patterns"]), int(state["partial_run"]))

    def gap(self, dt: float) -> bool:
        """Whether two epochs `dt` s apart are further apart than any training epochs (within TOLERANCE).

        Args:
            dt: the spacing of two epochs, s.

        Returns:
            True when dt > the largest training spacing x (1 + TOLERANCE).
        """
        return dt > self.spacing_s[1] * (1 + TOLERANCE)

    def outside(self, t: np.ndarray, mask: np.ndarray, reads_time: bool,
                imu_counts: np.ndarray | None = None) -> tuple[int, str] | None:
        """The first epoch of one trajectory outside the envelope, and how.

        Args:
            t: the epochs' times (N,), s.
            mask: beam availability (N, 4).
            reads_time: whether the estimator reads the time since the first epoch (a DeepONet's trunk); the span
                is judged only then.
            imu_counts: the IMU samples in each interval (t_{k-1}, t_k] (N,), where known; None: the IMU rate is
                not judged.

        Returns:
            (epoch index, the reason in words), or None if every epoch lies within.
        """
        t = np.asarray(t, dtype=np.float64)
        dt = np.diff(t, prepend=np.nan)  # unknown before the first epoch
        rates = np.asarray(imu_counts, dtype=np.float64) / dt if imu_counts is not None else np.full(len(t), np.nan)
        return self.first_outside(dt, t - t[0], patterns_of(mask), partial_runs(mask), rates, reads_time)

    def first_outside(self, dt: np.ndarray, elapsed: np.ndarray, patterns: np.ndarray, runs: np.ndarray,
                      rates: np.ndarray, reads_time: bool) -> tuple[int, str] | None:
        """The first epoch whose inputs leave the envelope, and how.

        NaN in `dt` or `rates` is not known (the first epoch's spacing and rate) and passes.

        Args:
            dt: each epoch's spacing from the previous one (N,), s.
            elapsed: each epoch's time since the first epoch (N,), s; judged only if `reads_time`.
            patterns: each epoch's beam pattern (N,) (`patterns_of`).
            runs: each epoch's run of consecutive epochs with a beam missing (N,) (`partial_runs`).
            rates: each epoch's IMU rate in its interval (N,), Hz.
            reads_time: whether the estimator reads the time since the first epoch.

        Returns:
            (epoch index, the reason in words) of the earliest epoch outside, or None if none is.
        """
        low, high = self.spacing_s[0] / (1 + TOLERANCE), self.spacing_s[1] * (1 + TOLERANCE)
        rate_low, rate_high = self.imu_rate_hz[0] / (1 + TOLERANCE), self.imu_rate_hz[1] * (1 + TOLERANCE)
        reasons = [
            ((dt < low) | (dt > high), lambda k: f"{dt[k]:.6g} s after the previous epoch, training's epochs were "
                                                 f"{self.spacing_s[0]:.6g} to {self.spacing_s[1]:.6g} s apart"),
            ((elapsed > self.span_s * (1 + TOLERANCE)) & reads_time,
             lambda k: f"{elapsed[k]:.6g} s since the first epoch, which the estimator reads; training's trajectories "
                       f"lasted {self.span_s:.6g} s at most"),
            (~self.had[patterns],
             lambda k: f"{shown_pattern(int(patterns[k]))} measured, a beam pattern training never had (it had "
                       f"{'; '.join(shown_pattern(p) for p in self.patterns)})"),
            (runs > self.partial_run, lambda k: f"{int(runs[k])} consecutive epochs with a beam missing, training had "
                                                f"{self.partial_run} at most"),
            ((rates < rate_low) | (rates > rate_high),
             lambda k: f"IMU at {rates[k]:.4g} Hz, training's was {self.imu_rate_hz[0]:.4g} to "
                       f"{self.imu_rate_hz[1]:.4g} Hz"),
        ]
        found = [(int(np.argmax(bad)), reason) for bad, reason in reasons if np.any(bad)]
        if not found:
            return None
        k, reason = min(found, key=lambda item: item[0])
        return k, reason(k)
