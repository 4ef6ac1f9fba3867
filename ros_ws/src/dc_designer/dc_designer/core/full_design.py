"""
The design core's entry: the strict design, then the relaxation ``config.relax`` names.

:func:`design_from_data` is :func:`dc_designer.core.design.design_with_relaxation` with the
relaxation module loaded from the registry (:mod:`dc_designer.core.relaxations`). The
loading is here, above the relaxations, because they build on the design: the strict design
below them never imports one, so no import (at load time or through ``importlib``) runs from
a relaxation back to the module that called it.
"""

import importlib

from dc_designer.core import relaxations
from dc_designer.core.config import DesignConfig
from dc_designer.core.design import design_with_relaxation
from dc_designer.core.relaxations import check_relaxation, NONE

__all__ = ['DesignConfig', 'design_from_data', 'load_relaxation']


def load_relaxation(name):
    """Return the module of relaxation ``name`` (imported on first use)."""
    if check_relaxation(name) == NONE:
        raise ValueError("relax: 'none' is the strict design, not a relaxation")
    return importlib.import_module('%s.%s' % (relaxations.__name__, name))


def design_from_data(X, U, model, config, X_next=None):
    """
    Design a gain from recorded data: strict, else relaxed as ``config.relax`` says.

    As :func:`dc_designer.core.design.design_with_relaxation` (the parameters and the
    result), with the relaxation ``config.relax`` names (none for ``'none'``).
    """
    relaxation = None if config.relax == NONE else load_relaxation(config.relax)
    return design_with_relaxation(X, U, model, config, relaxation, X_next)
