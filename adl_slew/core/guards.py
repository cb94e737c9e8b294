"""Input guards of the node graph and the limit monitor, ROS-free (numpy only).

- :class:`SampleGuard`: the consumer's defence: a non-finite value or a spike (a jump from
  the last accepted value larger than the signal can make in one sample) is rejected and
  replaced by the last accepted value (sample and hold), and counted; after
  ``max_rejects`` rejections in a row the new level is accepted (the signal did move).
- :class:`StreamTracker`: sample bookkeeping of a stamped stream: repeated or older samples
  (also after a time jump backwards) are ignored, gaps are counted, stale samples (older
  than a maximum age against the receiver's clock) and samples from the future (ahead of it
  by more than a maximum lead) are ignored, gaps longer than a maximum are told apart from
  the short ones a caller may fill, and stamp spacings that are not a whole number of the
  receiver's own sample periods reveal a sample-rate mismatch between nodes.
- :class:`LimitMonitor` watches the measured root moment against the allowable level, so that
  a run that exceeds it (for whatever reason) never does so silently: flagged
  ``limit_exceeded`` beyond the gauge noise, or ``limit_unverified`` within it.
"""
from __future__ import annotations

import math

import numpy as np

from .params import check_range

#: Status flag of a run whose measured root moment exceeded the allowable level
#: (:class:`LimitMonitor`).
LIMIT_FLAG = 'limit_exceeded'
#: Status flag of a run whose measured root moment came within the gauge noise of the
#: allowable level, so that the structure stayed within its limit could not be verified
#: (:class:`LimitMonitor`).
UNVERIFIED_FLAG = 'limit_unverified'


def mean_crest_ratio(window: int, omega_rad_s: float, dt_s: float) -> float:
    """The factor by which a moving mean of ``window`` samples lowers a crest of a mode.

    The gain of the mean at the mode's frequency, sin(w L dt / 2) / (L sin(w dt / 2)); 0 for
    a window of a period or more (w L dt >= 2 pi), whose mean tells nothing of a crest.

    Parameters
    ----------
    window : int
        Samples in the mean (L >= 1).
    omega_rad_s : float
        The mode's angular frequency (w) [rad/s].
    dt_s : float
        Sample period (dt) [s].

    Returns
    -------
    float
        The ratio, in [0, 1].
    """
    half = 0.5 * omega_rad_s * dt_s
    if not window * half < math.pi:
        return 0.0
    return math.sin(window * half) / (window * math.sin(half))


class LimitMonitor:
    """Detects a measured root moment above the allowable level, beyond the gauge noise, and
    one that came too close to it to verify that the structure stayed within its limit.

    Two moving means of the measured moment are compared with the allowable moment plus
    ``sigmas`` standard deviations of that mean's noise (the gauge noise over the square
    root of the window): a short one (``window`` samples) for a fast excursion, and a long
    one (``long_window``) whose noise is lower, for the slow first-mode crest an ADL run
    meets; either one above its level sets :attr:`exceeded` (flag :data:`LIMIT_FLAG`).
    With Table 1's noise (3.2 % of the allowable moment a sample) and 4 sigma: a mean of 5
    above 1.056 x the allowable level, or a mean of 41 above 1.020 x (over a first-mode crest
    the mean of 41 lies 0.37 % below the peak, so crests from about 1.024 x on are flagged).

    Below that no detector on the gauge alone can tell an exceedance from noise without
    false alarms, so a second, lower level tells that the limit could not be verified
    (:attr:`unverified`, flag :data:`UNVERIFIED_FLAG`): the long mean above the allowable
    level lowered by the mean's crest ratio (:func:`mean_crest_ratio` at the first flexible
    mode, ``omega_rad_s``) less ``verify_sigmas`` standard deviations of its noise. With
    Table 1 (omega_1 = 7.27 rad/s, 1 kHz: ratio 0.9963) and 2 sigma: a mean of 41 above
    0.986 x. A run whose first-mode crest reaches the allowable level carries one flag or
    the other with a probability of at least 97.7 % (the mean at the crest alone is above
    the lower level with that probability); the nominal ADL run (0.94 x, 10 sigma below
    the level) carries neither.

    The means are the same whatever the chunking of the stream (the short one a fixed-order
    sum over the window, the long one a difference of running sums accumulated sample by
    sample), so the offline harness and the controller node flag the same runs, at the same
    samples.

    Parameters
    ----------
    allowable_n_m : float
        Allowable root moment [N m].
    noise_std_n_m : float
        Standard deviation of the measured moment's noise [N m].
    window : int
        Samples in the short moving mean.
    sigmas : float
        Margin of :attr:`exceeded`, in standard deviations of the mean's noise.
    long_window : int
        Samples in the long moving mean (0: none, and no :attr:`unverified` either).
    omega_rad_s : float or None
        The first flexible mode's angular frequency [rad/s], for the crest ratio of the long
        mean (None: ratio 1).
    dt_s : float or None
        Sample period [s]; needed with ``omega_rad_s``.
    verify_sigmas : float
        Margin of :attr:`unverified` below the lowered allowable level, in standard
        deviations of the long mean's noise.

    Attributes
    ----------
    exceeded_at, unverified_at : int or None
        The first sample (counted from the first observed) whose mean was above the level
        of :attr:`exceeded`, of :attr:`unverified`; None until then.
    crest_ratio : float
        The long mean's crest ratio (1 without ``omega_rad_s``).
    unverified_threshold_n_m : float
        The level of :attr:`unverified` [N m] (inf without a long mean).
    """

    def __init__(self, allowable_n_m: float, noise_std_n_m: float, window: int = 5,
                 sigmas: float = 4.0, long_window: int = 41, omega_rad_s: float | None = None,
                 dt_s: float | None = None, verify_sigmas: float = 2.0):
        check_range('allowable_n_m', allowable_n_m, 0.0, None, low_open=True)
        check_range('noise_std_n_m', noise_std_n_m, 0.0)
        check_range('window', window, 1, 1000)
        check_range('long_window', long_window, 0, 100000)
        check_range('verify_sigmas', verify_sigmas, 0.0, 100.0)
        self.window = int(window)
        self.long_window = int(long_window)
        self.allowable_n_m = float(allowable_n_m)
        self.threshold_n_m = allowable_n_m + sigmas * noise_std_n_m / math.sqrt(self.window)
        self.crest_ratio = 1.0
        if omega_rad_s is not None:
            check_range('omega_rad_s', omega_rad_s, 0.0, None, low_open=True)
            check_range('dt_s', dt_s, 0.0, None, low_open=True)
            if self.long_window:
                self.crest_ratio = mean_crest_ratio(self.long_window, float(omega_rad_s),
                                                    float(dt_s))
        if self.long_window:
            sigma_long = noise_std_n_m / math.sqrt(self.long_window)
            self.long_threshold_n_m = allowable_n_m + sigmas * sigma_long
            self.unverified_threshold_n_m = (allowable_n_m * self.crest_ratio
                                             - verify_sigmas * sigma_long)
        else:
            self.long_threshold_n_m = self.unverified_threshold_n_m = math.inf
        self._tail: list = []     # the last window - 1 moments (Python floats)
        self._sums: list = [0.0]  # the last long_window running sums (Python floats)
        self.peak_ratio = 0.0
        self.long_peak_ratio = 0.0
        self.exceeded_at = None
        self.unverified_at = None
        self._seen = 0

    def observe(self, moment_n_m) -> bool:
        """Add measured moments; True if this call first found the level exceeded."""
        values = np.asarray(moment_n_m, dtype=float)
        if values.size == 1 and 1 < self.window == len(self._tail) + 1:
            return self._observe_one(float(values.flat[0]))
        before = self.exceeded_at
        tail = np.array(self._tail, dtype=float)
        x = np.concatenate([tail, values])
        n = x.size - self.window + 1
        found = []
        if n > 0:
            total = x[:n] + x[1:1 + n] if self.window > 1 else x[:n].copy()
            for i in range(2, self.window):
                total += x[i:i + n]
            mean = np.abs(total / self.window)
            peak = float(mean.max())
            self.peak_ratio = max(self.peak_ratio, peak / self.allowable_n_m)
            over = _first_above(mean, peak, self.threshold_n_m)
            if over is not None:
                # Sample index (from the first observed) of the last sample of that window.
                found.append(self._seen - tail.size + over + self.window - 1)
        if self.long_window and values.size:
            found += self._observe_long(values)
        self._seen += values.size
        self._tail = x[-(self.window - 1):].tolist() if self.window > 1 else []
        if found and before is None:
            self.exceeded_at = min(found)
        return self.exceeded_at is not None and before is None

    def _observe_long(self, values: np.ndarray) -> list:
        """The long mean over ``values``: the sample of its first window above the threshold
        (a list of one, or empty); notes the first above the unverified level and keeps the
        running sums."""
        w = self.long_window
        held = len(self._sums)
        # add.accumulate adds in order, as _observe_one does: the same sums in any chunking.
        sums = np.add.accumulate(np.concatenate([self._sums[-1:], values]))
        every = np.concatenate([self._sums[:-1], sums])
        self._sums = every[-(w + 1):].tolist() if every.size > w else every.tolist()
        if every.size <= w:
            return []
        mean = np.abs((every[w:] - every[:-w]) / w)
        peak = float(mean.max())
        self.long_peak_ratio = max(self.long_peak_ratio, peak / self.allowable_n_m)
        # every[j] is the sum of the first (seen - held + 1 + j) samples.
        first = self._seen - held + w
        if self.unverified_at is None:
            low = _first_above(mean, peak, self.unverified_threshold_n_m)
            if low is not None:
                self.unverified_at = first + low
        over = _first_above(mean, peak, self.long_threshold_n_m)
        return [] if over is None else [first + over]

    def _observe_one(self, value: float) -> bool:
        """:meth:`observe` of one sample (the node's case), with the same float operations."""
        tail = self._tail
        total = tail[0]
        for i in range(1, self.window - 1):
            total += tail[i]
        total += value
        mean = abs(total / self.window)
        self.peak_ratio = max(self.peak_ratio, mean / self.allowable_n_m)
        over = mean > self.threshold_n_m
        if self.long_window:
            sums = self._sums
            sums.append(sums[-1] + value)
            if len(sums) > self.long_window + 1:
                del sums[0]
            if len(sums) == self.long_window + 1:
                long_mean = abs((sums[-1] - sums[0]) / self.long_window)
                self.long_peak_ratio = max(self.long_peak_ratio,
                                           long_mean / self.allowable_n_m)
                over = over or long_mean > self.long_threshold_n_m
                if self.unverified_at is None and long_mean > self.unverified_threshold_n_m:
                    self.unverified_at = self._seen
        first = over and self.exceeded_at is None
        if first:
            self.exceeded_at = self._seen
        self._seen += 1
        self._tail = tail[1:] + [value]
        return first

    @property
    def exceeded(self) -> bool:
        """Whether the level was exceeded so far."""
        return self.exceeded_at is not None

    @property
    def unverified(self) -> bool:
        """Whether the long mean came within its noise of the allowable level so far (that the
        structure stayed within its limit could not be verified)."""
        return self.unverified_at is not None


def _first_above(mean: np.ndarray, peak: float, level: float) -> int | None:
    """Index of the first of ``mean`` above ``level`` (``peak``: their largest), or None."""
    # No mean above the level when the largest is not (nan: look at each).
    if peak <= level:
        return None
    over = np.flatnonzero(mean > level)
    return int(over[0]) if len(over) else None


#: Status flag of a run whose measured residual vibration is above the tolerance
#: (:class:`ResidualMonitor`).
RESIDUAL_FLAG = 'residual_exceeded'
#: Longest stretch of the residual window the residual is estimated over [s]: long enough
#: to tell the first mode's frequency (about two of its periods), short enough that a
#: damping of 2 % lowers its mean amplitude by only ~7 %.
RESIDUAL_FIT_S = 2.0
#: Band searched for each mode, as multiples of the model's frequency [-].
RESIDUAL_BAND = (0.6, 1.6)


class ResidualMonitor:
    """Estimates the residual vibration after the command from the measured root moment.

    Over the first :data:`RESIDUAL_FIT_S` of the residual window (or all of it, if
    shorter), the amplitude of each of the first three modes is read off a zero-padded
    spectrum of the measured moment less its mean: the largest sinusoid amplitude in
    :data:`RESIDUAL_BAND` x the model's frequency of that mode (so a plant that is not the
    model is still read at its own frequencies). Their sum estimates the residual's peak
    (``ManeuverMetrics.residual_root_moment_n_m`` of the true moment); it exceeds the
    tolerance, :attr:`exceeded` (flag :data:`RESIDUAL_FLAG`). With Table 1's noise (3.2 %
    of the allowable moment a sample) the noise alone reads about 0.2 % a mode; a damped
    plant's estimate is its mean amplitude over the stretch (2 % damping: ~7 % under the
    peak). The estimate only depends on the samples, not on how they were chunked.

    Parameters
    ----------
    allowable_n_m : float
        Allowable root moment [N m].
    tolerance_ratio : float
        Largest residual accepted, as a fraction of the allowable moment [-].
    omega_rad_s : sequence of float
        The model's flexible angular frequencies [rad/s], ascending (the first three are
        read; one is enough).
    dt_s : float
        Sample period [s].
    window : int
        Samples of the residual window (the stretch is at most :data:`RESIDUAL_FIT_S` of
        them).
    """

    def __init__(self, allowable_n_m: float, tolerance_ratio: float, omega_rad_s,
                 dt_s: float, window: int):
        check_range('allowable_n_m', allowable_n_m, 0.0, None, low_open=True)
        check_range('tolerance_ratio', tolerance_ratio, 0.0, 10.0, low_open=True)
        check_range('dt_s', dt_s, 0.0, None, low_open=True)
        check_range('window', window, 0, None)
        self.allowable_n_m = float(allowable_n_m)
        self.tolerance_ratio = float(tolerance_ratio)
        self.omega_rad_s = tuple(float(w) for w in omega_rad_s)[:3]
        for w in self.omega_rad_s:
            check_range('omega_rad_s', w, 0.0, None, low_open=True)
        self.dt_s = float(dt_s)
        self.samples = min(int(window), int(round(RESIDUAL_FIT_S / self.dt_s)))
        self._values: list[np.ndarray] = []
        self._seen = 0
        self._amplitudes: tuple | None = None

    def observe(self, moment_n_m) -> None:
        """Add measured moments of the residual window (those past the stretch are ignored)."""
        values = np.asarray(moment_n_m, dtype=float)[:max(0, self.samples - self._seen)]
        if values.size:
            self._values.append(values)
            self._seen += values.size

    @property
    def complete(self) -> bool:
        """Whether the stretch is complete (the estimate is made then, once)."""
        return self.samples > 1 and self._seen >= self.samples

    @property
    def amplitudes_n_m(self) -> tuple:
        """The estimated amplitude of each mode [N m] (empty until :attr:`complete`)."""
        if not self.complete:
            return ()
        if self._amplitudes is None:
            self._amplitudes = self._estimate()
        return self._amplitudes

    @property
    def residual_ratio(self) -> float | None:
        """The estimated residual over the allowable moment (None until :attr:`complete`)."""
        amplitudes = self.amplitudes_n_m
        return sum(amplitudes) / self.allowable_n_m if amplitudes else None

    @property
    def exceeded(self) -> bool:
        """Whether the estimated residual is above the tolerance."""
        ratio = self.residual_ratio
        return ratio is not None and not ratio <= self.tolerance_ratio

    def _estimate(self) -> tuple:
        x = np.concatenate(self._values)
        n = x.size
        x = x - x.mean()
        n_fft = 1 << int(math.ceil(math.log2(8 * n)))
        amplitude = 2.0 / n * np.abs(np.fft.rfft(x, n_fft))
        omega = 2.0 * math.pi * np.arange(amplitude.size) / (n_fft * self.dt_s)
        out = []
        for w in self.omega_rad_s:
            band = (omega >= RESIDUAL_BAND[0] * w) & (omega <= RESIDUAL_BAND[1] * w)
            out.append(float(amplitude[band].max()) if band.any() else 0.0)
        return tuple(out)


class SampleGuard:
    """Rejects non-finite values and spikes of a stream, holding the last accepted value.

    Parameters
    ----------
    spike_limits : sequence of float or None
        Per channel, the largest plausible change from the last accepted value in one sample
        (``None``: no spike check on that channel).
    max_rejects : int
        After this many spike rejections in a row the value is accepted as the new level.
    """

    def __init__(self, spike_limits, max_rejects: int = 5):
        self.spike_limits = tuple(spike_limits)
        self.max_rejects = int(max_rejects)
        self.last = None
        self.run = 0
        self.counts = {'non_finite': 0, 'spike': 0}

    def check(self, values, missing: int = 0) -> tuple[tuple, str | None]:
        """(the values to use, the reason they were replaced or None).

        ``missing`` samples lost since the last one widen the spike limits in proportion
        (the signal moves on while samples are lost).
        """
        values = tuple(float(v) for v in values)
        widen = 1 + max(0, int(missing))
        if not all(math.isfinite(v) for v in values):
            return self._reject(values, 'non_finite')
        if self.last is not None and self.run < self.max_rejects:
            for value, last, limit in zip(values, self.last, self.spike_limits):
                if limit is not None and abs(value - last) > limit * widen:
                    self.run += 1
                    return self._reject(values, 'spike')
        self.last = values
        self.run = 0
        return values, None

    def _reject(self, values: tuple, reason: str) -> tuple[tuple, str]:
        self.counts[reason] += 1
        if self.last is None:
            # Nothing to hold yet: zero for the non-finite channels.
            return tuple(v if math.isfinite(v) else 0.0 for v in values), reason
        return self.last, reason


class StreamTracker:
    """Order, gaps, staleness, leads and rate of a stream stamped with its sample times.

    Nothing here grows with the stamps: a stamp of 0, a negative one or one decades away
    costs what any other does, and :meth:`accept` tells the caller how many samples are
    missing, so that a caller that fills gaps checks :meth:`long_gap` first and never fills
    one longer than ``max_gap_s`` (a stream that restarted, or one sample with a stamp far
    from the others: the missing count is then anything up to ~1e19).

    Parameters
    ----------
    sample_rate_hz : float
        The receiver's own sample rate [Hz].
    max_age_s : float
        A sample older than this against the receiver's clock is stale [s]; 0 disables it.
    max_future_s : float
        A sample stamped more than this ahead of the receiver's clock is refused (counted
        ``future``) [s]; 0 disables it. Without it, one sample stamped ahead of the stream
        would make every real sample until then look older, and be ignored.
    max_gap_s : float
        A stamp further than this from the last accepted one (either way) is held back
        (counted ``jumps``) until the next sample continues from it; the stream then restarts
        there after a long gap (counted ``long_gaps``, not in ``gaps`` and ``missing``),
        which no caller fills [s]; 0 disables it (a stamp far back is then older, one far
        ahead a gap).

    Attributes
    ----------
    counts : dict
        ``older``, ``gaps``, ``missing``, ``stale``, ``rate_mismatch``; ``future``, and
        ``jumps`` and ``long_gaps``, too when their checks are on.
    max_gap_samples : int or None
        The longest gap a caller may fill [samples] (None: no limit).
    max_lead_ns : int or None
        The largest lead over the receiver's clock of a stamp not refused as stale or from
        the future so far [ns] (what a ``max_future_s`` must stay above).
    clock_offset_ns : int or None
        The first offset of a stamp from the receiver's clock larger than
        :data:`FOREIGN_CLOCK_S` [ns]: the stream and the receiver are on different clocks
        (simulation time against the wall clock); None until seen.
    """

    RATE_TOLERANCE = 0.05
    #: A stamp this far from the receiver's clock [s] is on another clock altogether.
    FOREIGN_CLOCK_S = 86400.0

    def __init__(self, sample_rate_hz: float, max_age_s: float = 0.0,
                 max_future_s: float = 0.0, max_gap_s: float = 0.0):
        check_range('sample_rate_hz', sample_rate_hz, 0.0, None, low_open=True)
        for name, value in (('max_age_s', max_age_s), ('max_future_s', max_future_s),
                            ('max_gap_s', max_gap_s)):
            check_range(name, value, 0.0)
        self.dt_ns = 1e9 / sample_rate_hz
        self.max_age_ns = max_age_s * 1e9
        self.max_future_ns = max_future_s * 1e9
        self.max_gap_samples = (max(1, int(round(max_gap_s * sample_rate_hz)))
                                if max_gap_s > 0.0 else None)
        self.last_ns = None
        self._jumped_ns = None
        self.max_lead_ns = None
        self.clock_offset_ns = None
        self._foreign_ns = self.FOREIGN_CLOCK_S * 1e9
        self.counts = {'older': 0, 'gaps': 0, 'missing': 0, 'stale': 0, 'rate_mismatch': 0}
        if self.max_future_ns > 0.0:
            self.counts['future'] = 0
        if self.max_gap_samples is not None:
            self.counts.update(jumps=0, long_gaps=0)

    def long_gap(self, missing: int) -> bool:
        """Whether ``missing`` samples are more than a caller may fill."""
        return self.max_gap_samples is not None and missing > self.max_gap_samples

    def accept(self, stamp_ns: int, now_ns: int | None = None) -> int | None:
        """Number of samples missing before this one (0 if none), or None to ignore it."""
        if now_ns is not None:
            lead = stamp_ns - now_ns
            if self.clock_offset_ns is None and abs(lead) > self._foreign_ns:
                self.clock_offset_ns = lead
            if self.max_age_ns > 0.0 and -lead > self.max_age_ns:
                self.counts['stale'] += 1
                return None
            if self.max_future_ns > 0.0 and lead > self.max_future_ns:
                self.counts['future'] += 1
                return None
            if self.max_lead_ns is None or lead > self.max_lead_ns:
                self.max_lead_ns = lead
        if self.last_ns is None:
            self.last_ns = stamp_ns
            return 0
        steps = (stamp_ns - self.last_ns) / self.dt_ns
        if self.max_gap_samples is not None and abs(steps) > self.max_gap_samples + 1:
            return self._jump(stamp_ns, steps)
        if steps <= 0.0:
            self.counts['older'] += 1
            return None
        whole = round(steps)
        if whole < 1 or abs(steps - whole) > self.RATE_TOLERANCE:
            # Spacing not a whole number of own periods: the sender runs at another rate.
            self.counts['rate_mismatch'] += 1
            if whole < 1:
                return None
        self.last_ns = stamp_ns
        self._jumped_ns = None
        missing = int(whole) - 1
        if missing > 0:
            self.counts['gaps'] += 1
            self.counts['missing'] += missing
        return missing

    def _jump(self, stamp_ns: int, steps: float) -> int | None:
        """A stamp more than ``max_gap_s`` away from the last one, either way.

        Held back (counted ``jumps``) until the next sample continues from it (a restarted
        stream, a long outage): the stream then restarts there (``long_gaps``), and the
        missing count returned is a long gap (backwards: the distance). So one sample stamped
        far from its stream (another publisher's, say) is refused and moves nothing.
        """
        held, self._jumped_ns = self._jumped_ns, stamp_ns
        if held is not None:
            after = (stamp_ns - held) / self.dt_ns
            if 0.5 < after and not self.long_gap(round(after) - 1):
                self.last_ns = stamp_ns
                self._jumped_ns = None
                self.counts['long_gaps'] += 1
                return abs(int(round(steps))) - 1
        self.counts['jumps'] += 1
        return None


def interpolate(last: tuple, new: tuple, missing: int) -> list[tuple]:
    """``missing`` samples linearly between the samples ``last`` and ``new`` (excluded)."""
    a, b = np.asarray(last, dtype=float), np.asarray(new, dtype=float)
    return [tuple(a + (b - a) * (j + 1) / (missing + 1)) for j in range(missing)]
