"""
Argument checks shared by every ``ssl_omni`` subcommand, so each is written once.

Each one fails before any work starts, with a message that names the value and the rule; the
command line turns it into one line on stderr and exit code 2.
"""

import argparse
import math
import os
import sys
import tempfile
from typing import Optional

from ssl_omni_sim.studies.sweep import ParamRange, parse_range


def finite_positive(text: str) -> float:
    """Return ``text`` as a finite number > 0 (an argparse type)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'must be a number, got {text!r}') from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return value


def integer_at_least(minimum: int):
    """Return an argparse type: ``text`` as an integer >= ``minimum``."""
    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f'must be an integer, got {text!r}') from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f'must be >= {minimum}, got {text!r}')
        return value
    integer.__name__ = f'integer >= {minimum}'
    return integer


#: --points and --jobs of ``ssl_omni sweep`` and ``ssl_omni compare``: at least one.
positive_int = integer_at_least(1)


def range_argument(text: str) -> ParamRange:
    """Return :func:`~ssl_omni_sim.studies.sweep.parse_range` of ``text`` (an argparse type)."""
    try:
        return parse_range(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def writable_file(text: str, extension: str = '') -> str:
    """
    Return ``text`` if a file can be written there (checked up front, by really trying).

    A real attempt, not ``os.access``: it also catches read-only file systems, and root.

    Raises
    ------
    ValueError
        If the name does not end in ``extension`` (when given), names a directory, its
        directory does not exist, or a file cannot be created or overwritten there.

    """
    path = os.path.abspath(text)
    if extension and not text.lower().endswith(extension):
        raise ValueError(f'must be a file name ending in {extension}, got {text!r}')
    if os.path.isdir(path):
        raise ValueError(f'must be a file, not a directory: {text!r}')
    folder = os.path.dirname(path)
    if not os.path.isdir(folder):
        raise ValueError(f'must be in an existing directory, got {text!r}')
    try:
        if os.path.exists(path):
            with open(path, 'ab'):
                pass
        else:
            with tempfile.NamedTemporaryFile(dir=folder, prefix='.ssl_omni_'):
                pass
    except OSError as error:
        raise ValueError(f'must be writable ({error.strerror}): {text!r}') from None
    return text


def writable_png(text: str) -> str:
    """Return ``text`` if a PNG can be written there (an argparse type)."""
    try:
        return writable_file(text, '.png')
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def check_output(option: str, text: Optional[str], extension: str = '') -> None:
    """Raise ValueError naming ``option`` if ``text`` cannot be written (None passes)."""
    if text is None:
        return
    try:
        writable_file(text, extension)
    except ValueError as error:
        raise ValueError(f'argument {option}: {error}') from None


def progress_bar(total: int, description: str, quiet: bool):
    """Return a tqdm bar of ``total`` runs on stderr (disabled with ``quiet``)."""
    # Imported here: ssl_omni builds every subcommand's parser, and only a run needs tqdm.
    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit='run', file=sys.stderr, disable=quiet,
                dynamic_ncols=True, mininterval=0.5)
