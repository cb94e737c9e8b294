"""The exit status of ``adl-slew bringup``: what the maneuver's outcome tells (ROS-free).

========  ==========================================================================
status    meaning
========  ==========================================================================
0         the maneuver ran as designed and stayed within its limit
1         graph failure: a node exited, stalled or did not connect (named on stderr)
2         bad input, refused before any node started (one line on stderr); also a
          graph that already has testbed nodes of another rig (named on stderr)
3         the maneuver exceeded its limit: the controller raised ``limit_exceeded``
          or the recorded ground truth's peak root moment is above the allowable
          level (``max_root_moment_ratio`` > 1)
4         the maneuver was disturbed (within its limit): a controller status flag
          that is not one of :data:`DECISION_FLAGS`, or the driver refused a plan or
          applied one late (``driver/plan_events``), or ``limit_unverified``: the
          measured moment came within the gauge noise of the allowable level, or
          ``residual_exceeded``: the residual vibration measured after the command is
          above ``controller.residual_tolerance_ratio``
130       interrupted (SIGINT or SIGTERM); every node stopped
========  ==========================================================================

Exceeding the limit wins over a disturbance: it is what a lab must see first. The
disturbance rule fails closed: the flags that are decisions of the command generator on a
plant that is not its model (:data:`DECISION_FLAGS`) leave a run undisturbed; every other
flag (a fault of the inputs, of the estimator, of the timing or of the plans, a limit
that could not be verified, a residual above its tolerance, including flags added later)
marks it disturbed.
"""
from __future__ import annotations

from dataclasses import dataclass

from adl_slew.core.guards import LIMIT_FLAG

OK = 0
LIMIT_EXCEEDED = 3
DISTURBED = 4

#: Flags that are the generator's designed answers to the plant it meets (the refined
#: estimate applied, a capped DL or A3, a plant off the model, the hold re-levelled for the
#: gain identified or left as it was, a mode-2 pulse in it, an estimate it judged implausible
#: or too early, a move too short to trigger): the maneuver went as designed.
DECISION_FLAGS = frozenset({'estimate_refined', 'a3_capped', 'dl_capped', 'model_mismatch',
                            'hold_corrected', 'hold_correction_refused', 'hold_mode2_pulse',
                            'no_trigger',
                            'estimate_rejected', 'estimate_early_ignored'})


@dataclass(frozen=True)
class Outcome:
    """A maneuver's exit status and why.

    Attributes
    ----------
    status : int
        :data:`OK`, :data:`LIMIT_EXCEEDED` or :data:`DISTURBED`.
    reasons : tuple of str
        What set the status (empty for :data:`OK`), for the one line on stderr.
    """

    status: int
    reasons: tuple = ()

    def __post_init__(self):
        if self.status not in (OK, LIMIT_EXCEEDED, DISTURBED):
            raise ValueError(f'status = {self.status!r} is not allowed; allowed: {OK}, '
                             f'{LIMIT_EXCEEDED}, {DISTURBED}')
        if (self.status == OK) != (not self.reasons):
            raise ValueError('reasons must be given exactly when the status is not OK')

    def message(self) -> str:
        """One line for stderr (empty for :data:`OK`)."""
        if self.status == OK:
            return ''
        what = 'limit exceeded' if self.status == LIMIT_EXCEEDED else 'maneuver disturbed'
        return f'{what} (exit status {self.status}): ' + '; '.join(self.reasons)


def outcome(summary: dict, plan_events=()) -> Outcome:
    """The outcome of one maneuver from its summary and its driver's plan events.

    Parameters
    ----------
    summary : dict
        The maneuver's summary (``SimulationResult.summary()``: ``flags``,
        ``max_root_moment_ratio``).
    plan_events : iterable of dict
        The recorded ``driver/plan_events`` values (``late_samples``, ``refused``).

    Returns
    -------
    Outcome
    """
    flags = list(summary.get('flags') or ())
    ratio = summary.get('max_root_moment_ratio')
    limit = []
    if LIMIT_FLAG in flags:
        limit.append(f'controller flag {LIMIT_FLAG}')
    # NaN compares False: a missing ratio is left to the flag.
    if ratio is not None and ratio > 1.0:
        limit.append(f'ground truth max root moment {ratio:.3f} x the allowable level')
    disturbed = [f'controller flag {flag}' for flag in flags
                 if flag != LIMIT_FLAG and flag not in DECISION_FLAGS]
    events = list(plan_events)
    refused = sum(1 for e in events if e.get('refused'))
    late = [e.get('late_samples') or 0 for e in events]
    if refused:
        disturbed.append(f'driver refused {refused} plan(s)')
    if any(late):
        disturbed.append(f'driver applied {sum(1 for n in late if n)} plan(s) late by '
                         f'{sum(late)} sample(s) in all')
    if limit:
        return Outcome(LIMIT_EXCEEDED, tuple(limit + disturbed))
    if disturbed:
        return Outcome(DISTURBED, tuple(disturbed))
    return Outcome(OK)
