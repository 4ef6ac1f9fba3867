"""
Command-line arguments shared by the offline tools: numbers, lists, the plant model.

Every bad value is refused by argparse with the option's name and what was expected
(exit status 2).
"""

import argparse
import math
import re

from dc_plant.model.models import (check_model_name, is_user_model, make_model,
                                   MODEL_NAMES_TEXT, parse_model_params)

# A value of a list option that starts with a minus sign: '-0.1,-1'.
_NEGATIVE_LIST = re.compile(r'^-[0-9.]')


def integer(minimum):
    """Return an argparse type: an integer ``>= minimum``."""
    def convert(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError('expected an integer but found %r' % text) \
                from None
        if value < minimum:
            raise argparse.ArgumentTypeError('expected an integer >= %d but found %d'
                                             % (minimum, value))
        return value
    return convert


def number(minimum):
    """Return an argparse type: a finite number ``>= minimum``."""
    def convert(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError('expected a number but found %r' % text) \
                from None
        if not math.isfinite(value) or value < minimum:
            raise argparse.ArgumentTypeError('expected a finite number >= %g but found %r'
                                             % (minimum, text))
        return value
    return convert


def parse_numbers(text):
    """
    Parse comma-separated finite numbers (``'1,0,0,.5'``) into a float list.

    Raises
    ------
    ValueError
        Saying what was expected.

    """
    try:
        values = [float(item) for item in text.split(',') if item.strip()]
    except ValueError:
        raise ValueError('expected comma-separated numbers but found %r' % text) from None
    if not values or not all(math.isfinite(value) for value in values):
        raise ValueError('expected finite comma-separated numbers but found %r' % text)
    return values


def number_list(text):
    """Return the numbers of ``text`` as an argparse type (see :func:`parse_numbers`)."""
    try:
        return parse_numbers(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def join_negative_lists(argv, options):
    """
    Return ``argv`` with ``--k0 -0.1,-1`` rewritten as ``--k0=-0.1,-1`` for ``options``.

    argparse takes a value that starts with ``-`` and is not a plain number for an option;
    list values often start with a minus sign.
    """
    out, argv, index = [], list(argv), 0
    while index < len(argv):
        item = argv[index]
        if item in options and index + 1 < len(argv) and _NEGATIVE_LIST.match(argv[index + 1]):
            out.append('%s=%s' % (item, argv[index + 1]))
            index += 2
            continue
        out.append(item)
        index += 1
    return out


MODEL_LIST_OPTIONS = ('--A', '--B')


def _model_name(text):
    """Return ``--model``'s value if it names a model (argparse type)."""
    try:
        return check_model_name(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def add_model_arguments(parser, parse=True):
    """
    Add ``--model``, ``--A`` and ``--B`` (the linear model's matrices, row-major).

    ``parse=False`` keeps ``--A`` and ``--B`` as text, for a tool that reports a bad value
    itself (:func:`model_from_arguments` parses them then).
    """
    kind = number_list if parse else str
    parser.add_argument('--model', type=_model_name, default='paper_example',
                        help='%s (default %%(default)s)' % MODEL_NAMES_TEXT)
    parser.add_argument('--model-params', default='',
                        help='constructor arguments of a user model class, a YAML mapping '
                        "(e.g. '{mass: 2.0}')")
    parser.add_argument('--A', type=kind, help='linear model: A, comma-separated row-major')
    parser.add_argument('--B', type=kind, help='linear model: B, comma-separated row-major')


def model_from_arguments(args):
    """
    Return ``(model, params)`` of ``--model``, ``--A`` and ``--B``.

    Raises
    ------
    ValueError
        Naming the option and what was expected.

    """
    if args.model == 'linear':
        if args.A is None or args.B is None:
            raise ValueError('--model linear: expected --A and --B (row-major, '
                             'comma-separated)')
        params = {}
        for name, value in (('A', args.A), ('B', args.B)):
            try:
                params[name] = parse_numbers(value) if isinstance(value, str) else value
            except ValueError as error:
                raise ValueError('--%s: %s' % (name, error)) from None
    else:
        if args.A is not None or args.B is not None:
            raise ValueError('--A, --B: apply to --model linear only')
        params = parse_model_params(args.model_params)
    if params and not is_user_model(args.model) and args.model != 'linear':
        raise ValueError('--model-params: only used with a user model class')
    if args.model == 'linear' and args.model_params:
        raise ValueError('--model-params: --model linear takes --A and --B')
    model = make_model(args.model, **dict(params))
    if model.name == 'linear':
        params = {'A': model.A.tolist(), 'B': model.B.tolist()}
    return model, params
