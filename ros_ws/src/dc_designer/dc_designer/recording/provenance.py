"""
Where a data set came from, and whether a designer may resume it (no rclpy).

A persisted data set (``dataset.npz``) carries a :class:`Provenance` as one JSON string
(array ``provenance``):

- ``identity``: what the pairs mean, the plant model and its parameters as the designer saw
  them, ``n_x``, ``n_u`` and the design weights ``Q``, ``R``, ``V``, ``W``;
- ``configuration``: the designer's other settings when the run started (formulation,
  gamma, relaxation, window, acceptance, ...), for the record;
- ``runs``: one entry per recording run (a designer process): its number, its start time
  (UTC), the stamps of the first and last pair it recorded and how many it recorded (a run
  0 of unknown origin holds pairs restored from a file without provenance);
- ``gains``: every gain the designer published, with its basis, the run and the pair count
  at publication. The designer knows the gains in force only through these and through the
  acceptance test's fit; an initial ``K`` or a ``ros2 param set`` on the controller is not
  recorded here.

:func:`resume_decision` is the rule of the designer's ``resume`` parameter: ``always``
resumes any data set whose dimensions fit, ``never`` none, ``auto`` only one whose identity
matches (a restart after a crash resumes, a new experiment does not). A data set not resumed
is set aside (:func:`dc_designer.recording.datafiles.set_aside`), never deleted.
"""

from dataclasses import dataclass, field
import json

import numpy as np

PROVENANCE_KEY = 'provenance'
RESUME_MODES = ('auto', 'always', 'never')
IDENTITY_FIELDS = ('model', 'model_parameters', 'n_x', 'n_u', 'weights')


def identity(model_name, model, weights, model_params=None):
    """
    Return the identity of a recording: model, its parameters, dimensions, weights.

    Parameters
    ----------
    model_name : str
        The designer's ``model`` parameter.
    model : PlantModel
        The model built from it (``linear``: its ``A``, ``B`` are the parameters).
    weights : tuple
        ``(Q, R, V, W)`` as the design uses them.
    model_params : dict, optional
        A user model class's constructor arguments (``model_params``).

    """
    parameters = {}
    if model_name == 'linear':
        parameters = {'A': np.asarray(model.A).tolist(), 'B': np.asarray(model.B).tolist()}
    elif model_params:
        parameters = json.loads(json.dumps(model_params, default=str))
    return {'model': model_name, 'model_parameters': parameters, 'n_x': int(model.n_x),
            'n_u': int(model.n_u),
            'weights': {name: np.asarray(value, dtype=float).tolist()
                        for name, value in zip('QRVW', weights)}}


def learned_identity(config):
    """
    Return the identity of a recording for learned vertices: no model, the given weights.

    The sizes are the data's (``None`` here); ``resume: auto`` resumes a data set recorded
    with the same weights, and the restored arrays fix the sizes.
    """
    return {'model': None, 'model_parameters': {}, 'vertices': 'learned', 'n_x': None,
            'n_u': None,
            'weights': {name: None if getattr(config, name) is None else
                        np.asarray(getattr(config, name), dtype=float).ravel().tolist()
                        for name in 'QRVW'}}


def _same(first, second):
    """Tell whether two JSON values are equal, numbers to 1e-12 relative."""
    if isinstance(first, dict) and isinstance(second, dict):
        return first.keys() == second.keys() and all(_same(first[k], second[k]) for k in first)
    if isinstance(first, list) and isinstance(second, list):
        return len(first) == len(second) and all(_same(a, b) for a, b in zip(first, second))
    if isinstance(first, (int, float)) and isinstance(second, (int, float)):
        return bool(np.isclose(first, second, rtol=1e-12, atol=0.0))
    return first == second


@dataclass
class Provenance:
    """
    The record of a data set (see the module docstring); mutable, owned by one designer.

    Attributes
    ----------
    identity : dict
        See :func:`identity`.
    configuration : dict
        The designer's settings when the newest run started.
    runs : list of dict
        ``run``, ``started``, ``first_stamp``, ``last_stamp``, ``pairs``.
    gains : list of dict
        ``published`` (count), ``K``, ``u_bar`` (an affine policy's offset, ``None`` for a
        linear one), ``basis``, ``run``, ``at_pair``, ``stamp`` (of the
        newest pair recorded at publication; the gain's time in an exported bag) and
        ``published_utc``.

    """

    identity: dict
    configuration: dict = field(default_factory=dict)
    runs: list = field(default_factory=list)
    gains: list = field(default_factory=list)

    def mismatches(self, other_identity):
        """Return the identity fields that differ from ``other_identity``."""
        return [name for name in IDENTITY_FIELDS
                if not _same(self.identity.get(name), other_identity.get(name))]

    def start_run(self, started, configuration, unknown_pairs=0):
        """
        Open a new run (numbered after the last); return its number.

        ``unknown_pairs`` restored from a file without provenance become a run 0 first.
        """
        if unknown_pairs:
            self.runs.append({'run': 0, 'started': None, 'first_stamp': None,
                              'last_stamp': None, 'pairs': int(unknown_pairs),
                              'origin': 'restored from a data set without provenance'})
        number = max([run['run'] for run in self.runs] + [0]) + 1
        self.runs.append({'run': number, 'started': started, 'first_stamp': None,
                          'last_stamp': None, 'pairs': 0})
        self.configuration = dict(configuration)
        return number

    def note_pairs(self, first_stamp, last_stamp, pairs):
        """Update the current run with the pairs recorded in it so far."""
        run = self.runs[-1]
        run.update(first_stamp=None if first_stamp is None else int(first_stamp),
                   last_stamp=None if last_stamp is None else int(last_stamp),
                   pairs=int(pairs))

    def note_gain(self, K, basis, at_pair, stamp=None, published_utc=None, u_bar=None):
        """Record a published gain (``u_bar``: an affine policy's offset, ``None``: linear)."""
        self.gains.append({'published': len(self.gains) + 1,
                           'K': np.asarray(K, dtype=float).tolist(),
                           'u_bar': None if u_bar is None else
                           np.asarray(u_bar, dtype=float).reshape(-1).tolist(),
                           'basis': basis,
                           'run': self.runs[-1]['run'] if self.runs else None,
                           'at_pair': int(at_pair),
                           'stamp': None if stamp is None else int(stamp),
                           'published_utc': published_utc})

    def runs_of_newest(self, kept):
        """Return the numbers of the runs the newest ``kept`` pairs were recorded in."""
        numbers, remaining = [], int(kept)
        for run in reversed(self.runs):
            if remaining <= 0:
                break
            if run['pairs']:
                numbers.append(run['run'])
                remaining -= run['pairs']
        return sorted(numbers)

    def to_json(self):
        """Return the record as one JSON string."""
        return json.dumps({'identity': self.identity, 'configuration': self.configuration,
                           'runs': self.runs, 'gains': self.gains}, allow_nan=False)

    @classmethod
    def from_dataset(cls, data):
        """
        Return the record stored in a loaded data set, or ``None`` when it has none.

        Raises
        ------
        ValueError
            The record is there but is not valid JSON of this layout.

        """
        if PROVENANCE_KEY not in data:
            return None
        try:
            record = json.loads(str(np.asarray(data[PROVENANCE_KEY])))
            return cls(identity=dict(record['identity']),
                       configuration=dict(record.get('configuration', {})),
                       runs=list(record['runs']), gains=list(record.get('gains', [])))
        except (ValueError, KeyError, TypeError) as error:
            raise ValueError('provenance: expected the JSON record of a data set (%s)'
                             % error) from None


def resume_decision(mode, stored, current_identity):
    """
    Decide whether a designer resumes a data set; return ``(resume, reason)``.

    Parameters
    ----------
    mode : {'auto', 'always', 'never'}
        The ``resume`` parameter.
    stored : Provenance or None
        The data set's record (``None``: it has none).
    current_identity : dict
        The starting designer's :func:`identity`.

    """
    if mode not in RESUME_MODES:
        raise ValueError('resume: expected one of %s but found %r' % (RESUME_MODES, mode))
    if mode == 'never':
        return False, 'resume is never'
    if mode == 'always':
        return True, 'resume is always'
    if stored is None:
        return False, 'it has no provenance, so it cannot be told apart from another experiment'
    differ = stored.mismatches(current_identity)
    if differ:
        return False, 'it was recorded with another %s' % ', '.join(differ)
    return True, 'same model, parameters, dimensions and weights'
