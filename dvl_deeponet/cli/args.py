"""The key=value arguments (Hydra-style, no dashes) of the plain command lines: predict, export, download."""

from __future__ import annotations

from ..errors import ConfigError


def parse_args(argv: list[str], required: tuple[str, ...], optional: tuple[str, ...] = (),
               one_of: tuple[str, ...] = (), usage: str = "") -> dict[str, str] | None:
    """Parse key=value arguments (Hydra-style, no dashes).

    Args:
        argv: the command line's arguments, without the program name.
        required: the keys that must be given, each with a value.
        optional: the keys that may be given.
        one_of: keys of which exactly one must be given (none of them is required alone).
        usage: the text printed for -h or --help.

    Returns:
        {key: value} of the arguments given; None after printing `usage` for -h/--help.

    Raises:
        ConfigError: an argument that is not key=value with a known key, a required key missing, or not exactly
            one of `one_of`.
    """
    if any(a in ("-h", "--help") for a in argv):
        print(usage.strip())
        return None
    allowed = (*required, *one_of, *optional)
    args: dict[str, str] = {}
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep or key not in allowed:
            raise ConfigError(f"{arg!r}: expected key=value with key one of {', '.join(allowed)}")
        args[key] = value
    if missing := [k for k in required if not args.get(k)]:
        raise ConfigError(f"missing {', '.join(f'{k}=...' for k in missing)} (see --help)")
    if one_of and sum(bool(args.get(k)) for k in one_of) != 1:
        raise ConfigError(f"give exactly one of {' or '.join(f'{k}=...' for k in one_of)} (see --help)")
    return args
