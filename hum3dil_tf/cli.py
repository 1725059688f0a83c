"""argparse types and one-line errors shared by train.py and eval.py.

A type raises argparse.ArgumentTypeError, which argparse reports naming the flag
("argument --data: ...") with exit status 2.
"""

import argparse
import os
import sys


def positive_int(text):
    """An integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def existing_folder(text):
    """The path of a folder that exists."""
    if not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text}: no such folder")
    return text


def existing_file(text):
    """The path of a file that exists."""
    if not os.path.isfile(text):
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return text


def folder_to_write(text):
    """The path of a folder to create or fill: not an existing file."""
    if os.path.exists(text) and not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a folder")
    return text


def file_to_write(suffix=None):
    """A type for the path of a file to write: its folder exists, it is not a folder, and it
    ends with suffix (when given)."""
    def check(text):
        folder = os.path.dirname(text) or "."
        if not os.path.isdir(folder):
            raise argparse.ArgumentTypeError(f"{text}: no such folder {folder}")
        if os.path.isdir(text):
            raise argparse.ArgumentTypeError(f"{text}: is a folder, expected a file")
        if suffix and not text.endswith(suffix):
            raise argparse.ArgumentTypeError(f"{text}: expected a {suffix} file")
        return text
    return check


def exit_with_error(parser, error):
    """Ends the CLI with one line 'PROG: error: MESSAGE' on stderr and status 2 (as
    parser.error, without the usage, for errors found after parsing)."""
    print(f"{parser.prog}: error: {error}", file=sys.stderr)
    sys.exit(2)
