"""The registry of mechanisms, in the order their sub-steps run within a
step when ids tie (ids order them otherwise: mechanisms/base.py).

Adding a mechanism is one new module here, implementing
mechanisms.base.Mechanism, plus its tests, plus one line in REGISTERED.
The scene schema, the time step, the step loop, checkpoints, snapshots'
counters, the kernel warm-up and scaling/mechanisms.py all iterate this
registry; none of them names a mechanism.
"""
from contextlib import contextmanager

from .base import BOTH, Mechanism, SubStep
from .crushing import Crushing
from .dilatancy import Dilatancy
from .inertia import Inertia
from .inlet import Inlet
from .mixing import Mixing
from .outlet import Outlet
from .rotation import Rotation
from .segregation import Segregation
from .stress import Stress
from .void_migration import VoidMigration

# Stress before crushing: crushing may read the stress field as it sets up.
REGISTERED = [VoidMigration, Segregation, Mixing, Stress, Crushing, Outlet, Inlet, Inertia, Dilatancy, Rotation]


def registered():
    """Every registered mechanism class, in registry order."""
    return tuple(REGISTERED)


def by_name(name):
    for cls in REGISTERED:
        if cls.name == name:
            return cls
    raise KeyError(f"no mechanism {name!r}; registered: {', '.join(c.name for c in REGISTERED)}")


@contextmanager
def registered_temporarily(cls):
    """Register cls for the duration of a with block (tests of new
    mechanisms register a toy one without editing this file)."""
    REGISTERED.append(cls)
    try:
        yield cls
    finally:
        REGISTERED.remove(cls)


__all__ = ["BOTH", "Mechanism", "SubStep", "registered", "by_name", "registered_temporarily",
           "VoidMigration", "Segregation", "Mixing", "Stress", "Crushing", "Outlet", "Inlet", "Inertia", "Dilatancy",
           "Rotation"]
