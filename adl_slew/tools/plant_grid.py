"""The plant mismatches a sweep varies: ``--vary NAME=VALUES`` and the grid they span (no ROS).

The names are the keyword arguments of :meth:`adl_slew.core.params.PlantParams.with_changes`,
read from its signature, so every mismatch the plant learns to take can be swept without a
change here.
"""
from __future__ import annotations

import inspect
import itertools
import typing
from decimal import Decimal, InvalidOperation

from adl_slew.core.params import PlantParams

#: What ``VALUES`` may be, for the refusal messages.
VALUES_FORM = 'a comma list of numbers (0.8,1,1.2) or start:stop:step (0.6:1.4:0.1)'
#: Largest number of values one ``start:stop:step`` may give (a typo guard).
MAX_RANGE_VALUES = 100_000


def plant_parameters() -> dict:
    """Name -> value type (``float`` or ``int``) of every keyword of ``PlantParams.with_changes``.

    Returns
    -------
    dict
        In the signature's order.
    """
    hints = typing.get_type_hints(PlantParams.with_changes)
    out = {}
    for name, param in inspect.signature(PlantParams.with_changes).parameters.items():
        if name == 'self' or param.kind not in (param.POSITIONAL_OR_KEYWORD,
                                                param.KEYWORD_ONLY):
            continue
        hint = hints.get(name, float)
        # `float | None` (None: keep the model's value) sweeps as its number type.
        args = [a for a in typing.get_args(hint) if a is not type(None)] or [hint]
        out[name] = int if args[0] is int else float
    return out


def _number(name: str, text: str, kind) -> Decimal:
    try:
        value = Decimal(text.strip())
    except InvalidOperation:
        value = None
    if value is None or not value.is_finite():
        raise ValueError(f'--vary {name}: value {text.strip()!r} is not a number '
                         f'(allowed: {VALUES_FORM})')
    if kind is int and value != value.to_integral_value():
        raise ValueError(f'--vary {name}: value {text.strip()!r} is not an integer '
                         f'(allowed: integers, {VALUES_FORM})')
    return value


def parse_values(name: str, text: str, kind=float) -> tuple:
    """The values of ``--vary NAME=VALUES``: a comma list, or ``start:stop:step`` (stop kept
    when the steps reach it). Decimal steps, so ``0.6:1.4:0.1`` gives 0.7, not 0.7000000000000001.

    Raises
    ------
    ValueError
        Naming ``--vary NAME``, the bad value and what is allowed.
    """
    text = text.strip()
    if not text:
        raise ValueError(f'--vary {name}: no values (allowed: {VALUES_FORM})')
    if ':' in text:
        parts = text.split(':')
        if len(parts) != 3:
            raise ValueError(f'--vary {name}: range {text!r} is not start:stop:step '
                             f'(allowed: {VALUES_FORM})')
        start, stop, step = (_number(name, p, kind) for p in parts)
        if step <= 0 or stop < start:
            raise ValueError(f'--vary {name}: range {text!r} needs step > 0 and stop >= start '
                             f'(allowed: {VALUES_FORM})')
        count = int((stop - start) / step) + 1
        if count > MAX_RANGE_VALUES:
            raise ValueError(f'--vary {name}: range {text!r} gives {count} values '
                             f'(allowed: at most {MAX_RANGE_VALUES})')
        decimals = [start + i * step for i in range(count)]
    else:
        decimals = [_number(name, p, kind) for p in text.split(',')]
    values = tuple(kind(d) for d in decimals)
    repeated = sorted({v for v in values if values.count(v) > 1})
    if repeated:
        raise ValueError(f'--vary {name}: value {repeated[0]!r} given twice '
                         f'(allowed: distinct values)')
    return values


def parse_vary(specs, plant: PlantParams | None = None) -> dict:
    """``--vary NAME=VALUES`` options -> {name: values}, each value checked on ``plant``.

    Parameters
    ----------
    specs : iterable of str
        The options' arguments, in the order given (the grid's order, outermost first).
    plant : PlantParams or None
        The model plant the values are applied to (default Table 1's), so that a value the
        plant refuses is refused here, before any run.

    Raises
    ------
    ValueError
        One line naming the option, the value and what is allowed.
    """
    known = plant_parameters()
    plant = PlantParams() if plant is None else plant
    out: dict = {}
    for spec in specs:
        name, sep, text = spec.partition('=')
        name = name.strip()
        if not sep:
            raise ValueError(f'--vary {spec!r} is not NAME=VALUES (allowed names: '
                             f'{", ".join(known)})')
        if name not in known:
            raise ValueError(f'--vary {name}: unknown plant parameter (allowed names: '
                             f'{", ".join(known)})')
        if name in out:
            raise ValueError(f'--vary {name}: given twice (allowed: each name once)')
        values = parse_values(name, text, known[name])
        for value in values:
            try:
                plant.with_changes(**{name: value})
            except ValueError as exc:
                raise ValueError(f'--vary {name}={value!r}: {exc}') from None
        out[name] = values
    return out


def grid_points(vary: dict) -> list:
    """The plants of a sweep: the product of the varied values, first name outermost.

    Returns
    -------
    list of dict
        ``{name: value}`` per point (``[{}]`` when nothing varies: the model itself).
    """
    names = list(vary)
    return [dict(zip(names, combo)) for combo in itertools.product(*vary.values())]
