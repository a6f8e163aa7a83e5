"""The vocabulary of scene checking, shared by config.py and the mechanism
modules: a Key describes one scene key (type, unit, default, valid range),
SceneError is the one exception a user sees for a scene that cannot run."""
import math
from dataclasses import dataclass


class SceneError(ValueError):
    """A scene that cannot be run, with a message meant for the user."""


@dataclass(frozen=True)
class Key:
    kind: str              # "int", "float", "bool", "str", "choice", "range", "list", "points",
                           # "names" (a list of strings out of choices), "texts" (any strings),
                           # "grains" (a table of [grains] keys, checked by the section that has it)
    default: object
    unit: str
    doc: str
    lo: float = None       # bounds for numbers (and every element of a list)
    hi: float = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple = ()
    length: tuple = ()     # allowed list lengths
    required: bool = False
    default_text: str = "" # how docs/scenes.md shows a default that is None
    valid_text: str = ""   # the valid range in words, where the kind's own text does not fit

    def range_text(self):
        if self.valid_text:
            return self.valid_text
        if self.kind == "choice":
            return ", ".join(f'"{c}"' for c in self.choices)
        if self.kind == "names":
            return "a list of " + ", ".join(f'"{c}"' for c in self.choices)
        if self.kind == "bool":
            return "true, false"
        if self.kind == "grains":
            return "a table of [grains] keys"
        if self.kind == "str":
            return "any path"
        if self.kind == "list" and self.choices:        # a list of words
            return f"{_lengths(self.length)} of " + ", ".join(f'"{c}"' for c in self.choices)
        if self.lo is None and self.hi is None:
            return "any"
        lo = "-inf" if self.lo is None else _fmt(self.lo)
        hi = "inf" if self.hi is None else _fmt(self.hi)
        text = f"{'(' if self.lo_open or self.lo is None else '['}{lo}, {hi}{')' if self.hi_open or self.hi is None else ']'}"
        if self.kind in ("list", "range", "points"):
            n = _lengths(self.length)
            text = (f"{n} [x, y] points, each in {text}" if self.kind == "points"
                    else f"{n} numbers, each in {text}")
        if self.kind == "range":
            text += ", ascending"
        return text


# Sections written as arrays of tables ([[mask]], [[outlet]], [[inlet]]): each table is
# checked key by key against the section's keys; a single [section] table
# is one entry.  The checked scene holds a list of tables for them.
TABLE_ARRAYS = ("mask", "outlet", "inlet")


def _lengths(allowed):
    lengths = sorted(allowed)
    # A long run of allowed lengths reads as lo–hi, not "2 or 3 or ... or 1024".
    if len(lengths) > 2 and lengths == list(range(lengths[0], lengths[-1] + 1)):
        return f"{lengths[0]}–{lengths[-1]}"
    return " or ".join(str(x) for x in lengths)


def _fmt(x):
    if isinstance(x, int):
        return str(x)
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


def cells_in(frac_range, n):
    """[first, stop) of the cells (of n) whose centres lie in the closed
    fraction range."""
    lo, hi = frac_range
    first = max(0, math.ceil(lo * n - 0.5))
    stop = min(n, math.floor(hi * n - 0.5) + 1)
    return first, max(first, stop)


# Common ranges of keys.
FRACTION = dict(lo=0.0, hi=1.0)
POSITIVE_SIZE = dict(lo=0.0, lo_open=True, hi=1e3)
SERIES = tuple(range(2, 1025))      # allowed lengths of a table column (time series, profile)


def increasing(where, name, values):
    """Raise unless values strictly increase."""
    if any(b <= a for a, b in zip(values, values[1:])):
        raise SceneError(f"{where} {name} = {values} must increase")
