"""
The relaxations, as a registry: what to do when no gain is quadratically stabilising.

A relaxation is a module of this package (its name is the ``relax`` value) that defines

- ``NAME``: its name;
- ``design(problem, strict) -> DesignResult``: given the
  :class:`~dc_designer.core.design.RelaxationProblem` (the data, the model's candidate
  models at every recorded point, their hull, the weights) and the strict design on the
  full hull, which had no gain, return the relaxed design, stating in its certificate
  scope what its gain is certified for.

The design (:func:`dc_designer.core.full_design.design_from_data`) tries the strict problem
first and calls a relaxation only when it finds no gain, so a relaxation never changes a
design that did not need one. Adding a relaxation is adding such a module: every list of
relaxations (the settings' check, the experiments' and the goldens' tables) reads
:func:`relaxation_names`, and the module is imported when a design asks for it
(:func:`dc_designer.core.full_design.load_relaxation`). A relaxation may use the design
core below the full design (:mod:`dc_designer.core.design`, the scope certificate, the
acceptance test) and another relaxation, never the full design or the redesign step that
loads it back.

This module only lists the package (it imports none of its modules), so the settings
(:mod:`dc_designer.core.config`) check a name without loading a relaxation.
"""

import pkgutil

from dc_common.validation import NamedValueError

NONE = 'none'


def relaxation_names():
    """Return ``'none'`` and the names of the available relaxations."""
    return (NONE,) + available_relaxations()


def available_relaxations():
    """Return the names of the available relaxations (the modules of this package)."""
    return tuple(sorted(info.name for info in pkgutil.iter_modules(__path__)
                        if not info.name.startswith('_')))


def check_relaxation(name):
    """Return ``name`` if it is ``'none'`` or a relaxation, else raise a ``NamedValueError``."""
    names = relaxation_names()
    if name not in names:
        raise NamedValueError('relax', 'expected one of %s but found %r'
                              % (', '.join(repr(n) for n in names), name))
    return name
