"""The exit status of a maneuver (``adl_slew.graph.outcome``, no ROS): limit exceeded wins
over disturbed, decision flags leave a run undisturbed, every other flag and every refused
or late plan marks it disturbed."""
import math

import pytest

from adl_slew.core.params import load_config
from adl_slew.core.simulate import simulate
from adl_slew.graph.outcome import (DECISION_FLAGS, DISTURBED, LIMIT_EXCEEDED, OK, Outcome,
                                    outcome)

ACCEPTED = {'late_samples': 0, 'refused': None}


def summary(ratio=0.9, flags=()):
    return {'max_root_moment_ratio': ratio, 'flags': list(flags)}


def test_a_clean_run_is_ok():
    told = outcome(summary(), [ACCEPTED, ACCEPTED])
    assert told == Outcome(OK) and told.message() == ''


@pytest.mark.parametrize('flag', sorted(DECISION_FLAGS))
def test_decision_flags_leave_a_run_undisturbed(flag):
    assert outcome(summary(flags=[flag])).status == OK


@pytest.mark.parametrize('flag', ['fallback_model', 'measurements_missing', 'estimate_late',
                                  'time_jump_backward', 'estimator_failed', 'timeout',
                                  'plan_invalid', 'limit_unverified',
                                  'a_flag_added_later'])
def test_every_other_flag_is_a_disturbance(flag):
    told = outcome(summary(flags=['estimate_refined', flag]))
    assert told.status == DISTURBED
    assert told.reasons == (f'controller flag {flag}',)
    assert told.message().startswith('maneuver disturbed (exit status 4): ')


def test_refused_and_late_plans_are_disturbances():
    told = outcome(summary(), [ACCEPTED, {'late_samples': 3, 'refused': None},
                               {'late_samples': 0, 'refused': 'torque above 1 N m'},
                               {'late_samples': 2, 'refused': None}])
    assert told.status == DISTURBED
    assert told.reasons == ('driver refused 1 plan(s)',
                            'driver applied 2 plan(s) late by 5 sample(s) in all')


@pytest.mark.parametrize('ratio, flags, status', [
    (1.0, (), OK),                      # at the allowable level: not above it
    (1.0001, (), LIMIT_EXCEEDED),       # ground truth alone
    (0.99, ('limit_exceeded',), LIMIT_EXCEEDED),   # the controller's flag alone
    (math.nan, (), OK),
    (None, ('limit_exceeded',), LIMIT_EXCEEDED),
    (0.99, ('limit_unverified',), DISTURBED),   # within the gauge noise of the level
    (1.01, ('limit_unverified',), LIMIT_EXCEEDED),  # and the ground truth over it
])
def test_limit(ratio, flags, status):
    assert outcome(summary(ratio, flags)).status == status


def test_an_exceeded_limit_wins_and_keeps_the_disturbances():
    told = outcome(summary(2.0, ['limit_exceeded', 'fallback_model']),
                   [{'late_samples': 1, 'refused': None}])
    assert told.status == LIMIT_EXCEEDED
    assert told.reasons == ('controller flag limit_exceeded',
                            'ground truth max root moment 2.000 x the allowable level',
                            'controller flag fallback_model',
                            'driver applied 1 plan(s) late by 1 sample(s) in all')
    assert told.message().startswith('limit exceeded (exit status 3): ')


def test_offline_runs_of_table_1():
    cfg = load_config()
    # Bang-bang goes over the limit; our ADL stays within it and is not disturbed offline.
    assert outcome(simulate(cfg, 'bang_bang', seed=0).summary()).status == LIMIT_EXCEEDED
    assert outcome(simulate(cfg, 'adl', seed=0).summary()).status == OK


@pytest.mark.parametrize('status, reasons', [(OK, ('x',)), (DISTURBED, ()), (7, ('x',))])
def test_outcome_validates(status, reasons):
    with pytest.raises(ValueError):
        Outcome(status, reasons)
