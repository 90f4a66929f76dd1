"""The user errors: bad input data, bad configuration, a run whose numbers are not numbers; one clear message each."""

from __future__ import annotations

from collections.abc import Iterator


class UserError(Exception):
    """An error the user can fix; the entry points print its message alone and exit non-zero."""


class DataError(UserError):
    """A data file is missing or does not match the A-KIT layout (the message names file, row, column)."""


class ConfigError(UserError):
    """A configuration option has a value that cannot be served (the message names the option)."""


class VariantError(ConfigError):
    """An estimator was asked for a scenario (variant) it cannot serve; a study skips such a job."""


class DivergedError(UserError):
    """A metric of a run is not finite or not a plausible velocity error: the run fails, it is never a result."""


class InputError(ConfigError, ValueError):
    """An inference input the estimator cannot serve (the message names the field and what was expected).

    A UserError, so the entry points print it as one line, and a ValueError, so that a caller of a stream step that
    catches ValueError catches it too.
    """


def causes(err: BaseException | None) -> Iterator[BaseException]:
    """err and the exceptions it was raised from or while handling, outermost first (each once).

    Args:
        err: the exception; None: nothing.

    Yields:
        err, then its __cause__ (else its __context__), and so on down the chain.
    """
    seen = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        yield err
        err = err.__cause__ or err.__context__
