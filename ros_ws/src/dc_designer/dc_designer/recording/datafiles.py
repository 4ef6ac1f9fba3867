"""
Data sets and design results on disk, written atomically (write, fsync, rename).

A data set is an ``.npz`` with ``X`` of shape ``(N, n_x)``, ``U`` of shape ``(N, n_u)`` and,
optionally, ``X_next`` of shape ``(N, n_x)`` (the successor of each state) and ``stamps``
(``(N,)`` int64 nanoseconds). The designer node saves this format and the ``design`` CLI
reads it.
"""

import datetime
import json
import os
import secrets

from dc_common.jsonable import json_ready
import numpy as np


class DataFileError(ValueError):
    """A data file is missing, unreadable or not of the expected layout."""


def _open_temp(path):
    """
    Create a new temp file beside ``path``; return ``(fd, temp path)``.

    Opened with mode ``0o666``, so the kernel applies the umask and the file gets the
    permissions a plain ``open`` would give it (``tempfile.mkstemp`` makes it ``0o600``).
    """
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    while True:
        tmp = os.path.join(directory, '.%s.%s.tmp' % (os.path.basename(path),
                                                      secrets.token_hex(6)))
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), tmp
        except FileExistsError:
            continue


def _atomic_write(path, write):
    """Write via ``write(file_object)`` into a temp file beside ``path``, then rename."""
    path = os.fspath(path)
    fd, tmp = _open_temp(path)
    try:
        with os.fdopen(fd, 'wb') as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_dataset(path, X, U, X_next=None, stamps=None, **extra):
    """Save a data set atomically; extra arrays are stored beside ``X`` and ``U``."""
    arrays = {'X': np.asarray(X, dtype=float), 'U': np.asarray(U, dtype=float)}
    if X_next is not None:
        arrays['X_next'] = np.asarray(X_next, dtype=float)
    if stamps is not None:
        arrays['stamps'] = np.asarray(stamps, dtype=np.int64)
    arrays.update({key: np.asarray(value) for key, value in extra.items()})
    _atomic_write(path, lambda handle: np.savez(handle, **arrays))


def load_dataset(path):
    """
    Load a data set.

    Returns
    -------
    dict
        ``X``, ``U`` and, when present, ``X_next`` and ``stamps`` (other arrays too).

    Raises
    ------
    DataFileError
        The file cannot be read or lacks ``X``/``U`` of consistent shapes.

    """
    try:
        with np.load(os.fspath(path), allow_pickle=False) as archive:
            data = {key: archive[key] for key in archive.files}
    except (OSError, ValueError) as error:
        raise DataFileError('data file %s: cannot read it as .npz (%s)' % (path, error)) \
            from None
    for key in ('X', 'U'):
        if key not in data:
            raise DataFileError('data file %s: expected an array %r, found %s'
                                % (path, key, sorted(data)))
        if data[key].ndim != 2:
            raise DataFileError('data file %s: %s: expected a 2-D array (N, n) but found '
                                'shape %s' % (path, key, data[key].shape))
    n = data['X'].shape[0]
    if data['U'].shape[0] != n:
        raise DataFileError('data file %s: X has %d rows but U has %d'
                            % (path, n, data['U'].shape[0]))
    if 'X_next' in data and data['X_next'].shape != data['X'].shape:
        raise DataFileError('data file %s: X_next: expected shape %s but found %s'
                            % (path, data['X'].shape, data['X_next'].shape))
    return data


def set_aside(path):
    """
    Move a data file aside beside itself, never deleting it; return the new path.

    ``dataset.npz`` becomes ``dataset.set-aside-<UTC time>-<token>.npz``.
    """
    path = os.fspath(path)
    stem, extension = os.path.splitext(path)
    when = datetime.datetime.now(datetime.timezone.utc).strftime('%Y%m%dT%H%M%SZ')
    target = '%s.set-aside-%s-%s%s' % (stem, when, secrets.token_hex(3), extension)
    os.replace(path, target)
    return target


def save_text(path, text):
    """Write ``text`` (UTF-8) to ``path`` atomically: a reader sees all of it or no file."""
    _atomic_write(path, lambda handle: handle.write(text.encode()))


def save_json(path, obj):
    """Write ``obj`` as indented, strict JSON atomically (non-finite floats as ``null``)."""
    save_text(path, json.dumps(json_ready(obj), indent=2, sort_keys=False, allow_nan=False)
              + '\n')
