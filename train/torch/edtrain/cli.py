"""The trainer's command lines: bad input is a message and exit status 2, never a traceback."""
import sys

from .data import InputError


def main(job, parse_args, argv=None):
    """Runs `job` on the parsed `argv` (default: the process's arguments); returns the exit status."""
    try:
        job(parse_args(argv if argv is not None else sys.argv[1:]))
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


def embodiment_weights(text):
    """`--embodiment-weights uav:3,ugv:2` as {name: weight} ({} for none)."""
    weights = {}
    for item in (text or "").split(","):
        if item:
            name, _, w = item.partition(":")
            try:
                weights[name] = float(w)
            except ValueError:
                raise InputError(f"--embodiment-weights {text!r}: NAME:WEIGHT pairs, e.g. uav:3,ugv:2") from None
    return weights
