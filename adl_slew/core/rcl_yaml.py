"""Reading ROS 2 parameter YAML as rcl does, without rcl.

rcl (``rcl_yaml_param_parser``) types every unquoted scalar itself instead of using YAML 1.1
tags, so PyYAML's ``safe_load`` reads some files differently from the nodes: ``5e-3`` and
``1E9`` are strings to PyYAML but doubles to rcl, ``y`` and ``n`` are booleans to rcl only,
``0b101`` or ``1:30`` are integers to PyYAML and strings to rcl. :func:`rcl_scalar` states
rcl's rule (boolean words, then a C ``strtol`` integer with base prefix, then a C ``strtod``
double, else a string; quoted scalars are always strings) and :func:`load_rcl_yaml` applies
it to a whole document, so the offline tools and the nodes read one file the same way.
"""
from __future__ import annotations

import math
import re
import sys
from typing import Any

import yaml

_TRUE = frozenset('Y y yes Yes YES true True TRUE on On ON'.split())
_FALSE = frozenset('N n no No NO false False FALSE off Off OFF'.split())
_SPECIAL = {'.nan': math.nan, '.NaN': math.nan, '.NAN': math.nan}
_SPECIAL.update({sign + word: (-math.inf if sign == '-' else math.inf)
                 for sign in ('', '+', '-') for word in ('.inf', '.Inf', '.INF')})
# C strtol with base 0: optional sign, then 0x hex, 0 octal or decimal digits; C strtod:
# decimal with optional exponent, hex with optional binary exponent, inf/infinity/nan.
_INT = re.compile(r'\s*[+-]?(?:0[xX][0-9a-fA-F]+|0[0-7]*|[1-9][0-9]*)')
_DECIMAL = re.compile(r'\s*[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?')
_HEX = re.compile(r'\s*[+-]?0[xX](?:[0-9a-fA-F]+\.?[0-9a-fA-F]*|\.[0-9a-fA-F]+)'
                  r'(?:[pP][+-]?[0-9]+)?')
_WORD = re.compile(r'\s*[+-]?(?:inf|infinity|nan(?:\([0-9A-Za-z_]*\))?)', re.IGNORECASE)
_INT64 = (-2 ** 63, 2 ** 63 - 1)


def _strtod(text: str) -> float | None:
    """The double C ``strtod`` reads from all of ``text``, or None (not a number, or out of
    range: glibc reports overflow and underflow to a subnormal or zero as ERANGE)."""
    if _DECIMAL.fullmatch(text):
        value = float(text)
        mantissa = re.split(r'[eE]', text)[0]
    elif _HEX.fullmatch(text):
        body = text.strip()
        sign = -1.0 if body.startswith('-') else 1.0
        body = body.lstrip('+-')
        if not re.search(r'[pP]', body):
            body += 'p0'
        try:
            value = sign * float.fromhex(body)
        except OverflowError:
            return None
        mantissa = body.split('p')[0].split('P')[0][2:]
    elif _WORD.fullmatch(text):
        word = text.strip().lower()
        sign = -1.0 if word.startswith('-') else 1.0
        return sign * (math.nan if 'nan' in word else math.inf)
    else:
        return None
    nonzero = any(c not in '0.+-' for c in mantissa.strip())
    if math.isinf(value) or (nonzero and abs(value) < sys.float_info.min):
        return None
    return value


def rcl_scalar(text: str, quoted: bool = False) -> Any:
    """The value rcl gives the YAML scalar ``text``: bool, int, float or str.

    Parameters
    ----------
    text : str
        The scalar as written (without quotes).
    quoted : bool
        Whether it was single- or double-quoted (then it is always a string).
    """
    if quoted:
        return text
    if text in _TRUE:
        return True
    if text in _FALSE:
        return False
    if _INT.fullmatch(text):
        body = text.strip()
        sign = -1 if body.startswith('-') else 1
        digits = body.lstrip('+-')
        if digits[:2] in ('0x', '0X'):
            value = sign * int(digits, 16)
        elif digits.startswith('0') and len(digits) > 1:
            value = sign * int(digits, 8)
        else:
            value = sign * int(digits)
        if _INT64[0] <= value <= _INT64[1]:
            return value
        # strtol overflowed (ERANGE): rcl tries a double next.
    if text in _SPECIAL:
        return _SPECIAL[text]
    value = _strtod(text)
    return text if value is None else value


def _value(node: yaml.Node, where: str) -> Any:
    if isinstance(node, yaml.MappingNode):
        out = {}
        for key, child in node.value:
            if not isinstance(key, yaml.ScalarNode):
                raise ValueError(f'{where}: a key at line {key.start_mark.line + 1} is not a '
                                 'plain name')
            out[key.value] = _value(child, where)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_value(child, where) for child in node.value]
    if node.style not in ("'", '"') and node.value == '':
        raise ValueError(f'{where}: no value at line {node.start_mark.line + 1}')
    return rcl_scalar(node.value, quoted=node.style in ("'", '"'))


def load_rcl_yaml(text: str, where: str) -> Any:
    """Parse a YAML document with rcl's scalar typing (see :func:`rcl_scalar`).

    Raises
    ------
    ValueError
        On YAML syntax errors, in one line naming ``where``, the problem and its line.
    """
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = exc.problem or exc.context or 'not valid YAML'
        raise ValueError(f'{where} is not valid YAML: {problem}{line}') from None
    except yaml.YAMLError as exc:
        text_ = ' '.join(str(exc).split())
        raise ValueError(f'{where} is not valid YAML: {text_}') from None
    return None if node is None else _value(node, where)
