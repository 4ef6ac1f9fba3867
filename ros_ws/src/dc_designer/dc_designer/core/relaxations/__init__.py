"""
The relaxations, as a registry: what to do when no gain is quadratically stabilising.

A relaxation is a module of this package (its name is the ``relax`` value) that defines

- ``NAME``: its name;
- ``design(problem, strict) -> DesignResult``: given the
  :class:`~dc_designer.core.design.RelaxationProblem` (the data, the model's candidate
  models at every recorded point, their hull, the weights) and the strict design on the
  full hull, which had no gain, return the relaxed design, stating in its certificate
  scope what its gain is certified for.

``design_from_data`` (:mod:`dc_designer.core.design`) tries the strict problem first and
calls a relaxation only when it finds no gain, so a relaxation never changes a design that
did not need one. Adding a relaxation is adding such a module; it is imported when a design
asks for it. A relaxation may use everything of the design core below it (the scope
certificate, the acceptance test, the redesign step).
"""

import importlib
import pkgutil

NONE = 'none'


def relaxation_names():
    """Return ``'none'`` and the names of the available relaxations."""
    return (NONE,) + tuple(sorted(info.name for info in pkgutil.iter_modules(__path__)
                                  if not info.name.startswith('_')))


def check_relaxation(name):
    """Return ``name`` if it is ``'none'`` or a relaxation, else raise ``ValueError``."""
    names = relaxation_names()
    if name not in names:
        raise ValueError('relax: expected one of %s but found %r'
                         % (', '.join(repr(n) for n in names), name))
    return name


def load_relaxation(name):
    """Return the module of relaxation ``name`` (imported on first use)."""
    if check_relaxation(name) == NONE:
        raise ValueError("relax: 'none' is the strict design, not a relaxation")
    return importlib.import_module('%s.%s' % (__name__, name))
