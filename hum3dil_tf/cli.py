"""argparse types, flags of config fields and one-line errors shared by the CLIs.

A type raises argparse.ArgumentTypeError, which argparse reports naming the flag
("argument --data: ...") with exit status 2.
"""

import argparse
import contextlib
import dataclasses
import math
import os
import sys
import typing
import urllib.parse

# TrainConfig and DataConfig field -> (its flag, help): the one spelling of the training flags
# of every CLI (train.py takes them all, the experiments some); type and default are the
# field's (add_config_flags).
TRAIN_FLAGS = {
    "lambda_2d": ("--lambda", "weight of the 2D reprojection loss (px) against L3D (m), >= 0"),
    "batch_size": ("--batch-size", None),
    "epochs": ("--epochs", None),
    "steps_per_epoch": ("--steps-per-epoch", "0: one pass over the train split"),
    "learning_rate": ("--lr", None),
    "lr_decay_rate": ("--lr-decay", "learning-rate factor applied once per epoch, in (0, 1] "
                                    "(--lr-schedule exponential)"),
    "lr_schedule": ("--lr-schedule", "exponential (the paper's: --lr-decay once per epoch) or "
                                     "cosine (to 0 over the run)"),
    "warmup_steps": ("--warmup-steps", "the learning rate ramps up linearly over these first "
                                       "steps (0: none)"),
    "seed": ("--seed", "seed of the data order, the initial weights and the Fourier features"),
    "precision": ("--precision", "Keras dtype policy: float32, or mixed_bfloat16 (bfloat16 "
                                 "U-Net and backbone; geometry, losses and outputs float32)"),
}
DATA_FLAGS = {
    "frac_3d": ("--frac-3d", "fraction of each batch with 3D labels (exact)"),
    "point_buckets": ("--point-buckets", "pad each batch to the smallest of this many point "
                                         "counts that holds it, batches grouped by point "
                                         "count (0: pad to the preset's max_points)"),
    "augment": ("--augment", "flip / point jitter / colour jitter (not in the paper)"),
    "cache_examples": ("--cache-examples", "decode the train split once and hold it in memory "
                                           "(faster steps on a CPU; needs the RAM)"),
    "data_weights": ("--data-weights", "with several --data, one weight each, in order, e.g. "
                                       "0.7,0.3: the share of each in the 3D part and in the "
                                       "2D part of every batch (default: each in proportion "
                                       "to its examples of that kind)"),
}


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


def http_url(text):
    """An http:// or https:// URL with a host (and a port in 0..65535 when given)."""
    parts = urllib.parse.urlsplit(text)
    try:
        port_in_range = parts.port is None or 0 <= parts.port <= 65535
    except ValueError:  # a port that is not a number, or beyond 65535
        port_in_range = False
    if parts.scheme not in ("http", "https") or not parts.hostname or not port_in_range:
        raise argparse.ArgumentTypeError(
            f"expected an http:// or https:// URL with a host (and a port of 0..65535), "
            f"got {text!r}")
    return text


def folder_to_write(text):
    """The path of a folder to create or fill: not empty, not an existing file."""
    if not text:
        raise argparse.ArgumentTypeError("expected the path of a folder, got an empty string")
    if os.path.exists(text) and not os.path.isdir(text):
        raise argparse.ArgumentTypeError(f"{text}: exists and is not a folder")
    return text


def check_distinct_folders(parser, flag, folders):
    """Ends the CLI naming flag when two of folders (its values) are the same folder."""
    seen = {}
    for folder in folders:
        real = os.path.realpath(folder)
        if real in seen:
            parser.error(f"argument {flag}: {folder} is given twice (as {seen[real]}); "
                         "give each folder once")
        seen[real] = folder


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


def add_config_flags(parser, config_class, flags):
    """Adds to parser a flag for each field of the dataclass config_class that flags
    ({field: (flag, help)}) names: the field is the flag's dest, and its type and default come
    from the dataclass (a bool field is a switch, off by default; a Tuple[X, ...] field takes
    its items separated by commas, comma_list)."""
    for field in dataclasses.fields(config_class):
        if field.name in flags:
            flag, help = flags[field.name]
            if field.type is bool:
                parser.add_argument(flag, dest=field.name, action="store_true", help=help)
            elif typing.get_origin(field.type) is tuple:
                parser.add_argument(flag, dest=field.name,
                                    type=comma_list(typing.get_args(field.type)[0]),
                                    default=field.default, help=help)
            else:
                parser.add_argument(flag, dest=field.name, type=field.type,
                                    default=field.default, help=help)


def comma_list(item_type):
    """A type for items of item_type separated by commas ("0.7,0.3"), as a tuple."""
    def check(text):
        try:
            return tuple(item_type(item) for item in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {item_type.__name__} values separated by commas, got {text!r}"
            ) from None
    return check


def train_flags(*fields, **helps):
    """The entries of TRAIN_FLAGS and DATA_FLAGS for fields, each help replaced where helps
    names its field."""
    known = {**TRAIN_FLAGS, **DATA_FLAGS}
    return {field: (known[field][0], helps.get(field, known[field][1])) for field in fields}


def config_from_flags(parser, config_class, args, flags):
    """config_class with its fields among flags (add_config_flags) from args, the others their
    defaults; a value that the config refuses ends the CLI naming its flag (flag_errors)."""
    fields = {field.name for field in dataclasses.fields(config_class)}
    with flag_errors(parser, flags):
        return config_class(**{name: getattr(args, name) for name in flags if name in fields})


@contextlib.contextmanager
def flag_errors(parser, flags):
    """A ValueError "FIELD: ..." raised in the block ends the CLI naming FIELD's flag of flags
    ({field: (flag, help)})."""
    try:
        yield
    except ValueError as error:
        parser.error(f"argument {flags[str(error).split(':')[0]][0]}: {error}")


def exit_with_error(parser, error):
    """Ends the CLI with one line 'PROG: error: MESSAGE' on stderr and status 2 (as
    parser.error, without the usage, for errors found after parsing)."""
    print(f"{parser.prog}: error: {error}", file=sys.stderr)
    sys.exit(2)


def integer_at_least(minimum):
    """A type for an integer >= minimum."""
    def check(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected an integer >= {minimum}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {value}")
        return value
    return check


def finite_number(low=-math.inf, high=math.inf, low_open=False, high_open=False):
    """A type for a finite float from low to high (each end included unless *_open)."""
    if math.isfinite(low) and math.isfinite(high):
        expected = (f"a number in {'(' if low_open else '['}{low:g}, {high:g}"
                    f"{')' if high_open else ']'}")
    elif math.isfinite(low):
        expected = f"a number {'>' if low_open else '>='} {low:g}"
    elif math.isfinite(high):
        expected = f"a number {'<' if high_open else '<='} {high:g}"
    else:
        expected = "a finite number"

    def check(text):
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and (low < value if low_open else low <= value)
                and (value < high if high_open else value <= high)):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
        return value
    return check
