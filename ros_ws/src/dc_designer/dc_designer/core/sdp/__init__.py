"""
The SDP backends, as a registry: one module per backend, found by name, loaded when chosen.

A backend is a module ``<name>_backend`` of this package that imports the problem statement
(:mod:`dc_designer.core.sdp.spec`, and :mod:`~dc_designer.core.sdp.conic` if it wants) and no
other backend, and defines

- ``NAME``: its name;
- ``solve(spec, solver_options=None) -> SdpSolution``;
- ``solve_fixed_gain(problem, solver_options=None) -> FixedGainSolution``.

Adding a backend is adding such a module. It is imported only when a design asks for it, so
a design on the default backend (``'clarabel'``, the conic problem assembled directly) never
imports cvxpy; ``'cvxpy'`` is the readable reference the tests hold the default to.
"""

import importlib
import pkgutil

from dc_common.validation import NamedValueError

DEFAULT_BACKEND = 'clarabel'
_SUFFIX = '_backend'


def backend_names():
    """Return the names of the available backends, sorted."""
    return tuple(sorted(info.name[:-len(_SUFFIX)] for info in pkgutil.iter_modules(__path__)
                        if info.name.endswith(_SUFFIX)))


def check_backend(name):
    """Return ``name`` if it is a backend, else raise a ``NamedValueError`` naming ``backend``."""
    names = backend_names()
    if name not in names:
        raise NamedValueError('backend', 'expected one of %s but found %r'
                              % (', '.join(repr(n) for n in names), name))
    return name


def load_backend(name):
    """Return the module of backend ``name`` (imported on first use)."""
    return importlib.import_module('%s.%s%s' % (__name__, check_backend(name), _SUFFIX))


def solve_spec(spec, backend=DEFAULT_BACKEND, solver_options=None):
    """
    Check ``spec`` and solve it with ``backend``.

    Returns
    -------
    dc_designer.core.sdp.spec.SdpSolution

    Raises
    ------
    ValueError
        A spec no backend can state (naming the field), an unknown backend or setting.

    """
    module = load_backend(backend)
    spec.check()
    return module.solve(spec, solver_options)


def solve_fixed_gain(problem, backend=DEFAULT_BACKEND, solver_options=None):
    """Solve a :class:`~dc_designer.core.sdp.spec.FixedGainProblem` with ``backend``."""
    return load_backend(backend).solve_fixed_gain(problem, solver_options)
